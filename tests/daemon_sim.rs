//! The daemon loop on the simulated clock and tank, as fast as it computes: schedule, the
//! tracking filter's clock, localization, commands, fins and the results log together.

use std::sync::Arc;

use fishloc::config::{distance, Config, DepthBackend, DEFAULT_TOML};
use fishloc::core::depth::sound_speed_m_s;
use fishloc::core::protocol::{Fin, FinCommand};
use fishloc::robot::audio::{AudioError, AudioSource, CaptureReport, CaptureWindow};
use fishloc::robot::clock::{Clock, SimClock};
use fishloc::robot::daemon::{CycleReport, Daemon, DaemonError, DaemonParts, StopReason};
use fishloc::robot::depth::{DepthError, DepthGauge, DepthReading, DepthSensor};
use fishloc::robot::fins::{FinLevels, FinStateMachine, SharedFins, SimFins};
use fishloc::robot::notify::NullNotifier;
use fishloc::robot::sink::JsonlFile;
use fishloc::robot::track::ClockRejection;
use fishloc::sim::depth::SimDepthSensor;
use fishloc::sim::source::{CaptureTruth, CommandPlan, RobotCircle, SimSettings, SimSource, TruthLog};

const START: f64 = 1_797_000_003.3;

/// The default simulated robot (circling where the speakers' geometry is good, 30 dB), with a
/// command every fourth period.
fn settings() -> SimSettings {
    SimSettings {
        commands: CommandPlan::EveryKth { k: 4 },
        ..SimSettings::default()
    }
}

struct Run {
    reports: Vec<CycleReport>,
    truths: Vec<CaptureTruth>,
    transitions: Vec<fishloc::robot::fins::PinTransition>,
    lines: Vec<serde_json::Value>,
    stop: Result<StopReason, DaemonError>,
}

fn run_daemon(
    config: Config,
    clock: Arc<SimClock>,
    source: Box<dyn AudioSource>,
    truths: TruthLog,
    cycles: u64,
) -> Run {
    run_daemon_with_depth(config, clock, source, truths, cycles, None)
}

fn run_daemon_with_depth(
    config: Config,
    clock: Arc<SimClock>,
    source: Box<dyn AudioSource>,
    truths: TruthLog,
    cycles: u64,
    depth: Option<DepthGauge>,
) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("results.jsonl");
    let sim_fins = SimFins::new(clock.clone());
    let mut daemon = Daemon::new(DaemonParts {
        config,
        clock: clock.clone(),
        source,
        sink: Box::new(JsonlFile::open(&log).unwrap()),
        outputs: Vec::new(),
        fins: SharedFins::new(sim_fins.clone()),
        notifier: Arc::new(NullNotifier),
        clock_runs_by_itself: false,
    })
    .unwrap();
    if let Some(gauge) = depth {
        daemon = daemon.with_depth(gauge);
    }
    let mut reports = Vec::new();
    let stop = daemon.run(&|| false, Some(cycles), &mut |r| reports.push(r.clone()));
    let lines = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    Run {
        reports,
        truths: truths.all(),
        transitions: sim_fins.transitions(),
        lines,
        stop,
    }
}

/// Withheld cycles in a row after which the filter restarts from the single fix.
fn reinit_after() -> usize {
    Config::default().tracking.reinit_after
}

fn sim_run(clock: Arc<SimClock>, cycles: u64) -> Run {
    let source = SimSource::new(&Config::default(), clock.clone(), settings()).unwrap();
    let truths = source.truths();
    run_daemon(Config::default(), clock, Box::new(source), truths, cycles)
}

#[test]
fn two_hundred_cycles_with_a_drifting_clock_and_a_moving_robot() {
    let clock = Arc::new(
        SimClock::new(START, 0.0)
            .unwrap()
            .with_drift_ppm(50.0)
            .with_offset_s(0.03),
    );
    let cycles = 200;
    let run = sim_run(Arc::clone(&clock), cycles);
    assert_eq!(*run.stop.as_ref().unwrap(), StopReason::CyclesDone);
    assert_eq!(run.reports.len(), cycles as usize);
    assert_eq!(run.truths.len(), cycles as usize);
    assert_eq!(run.lines.len(), cycles as usize, "one results line per cycle");

    // Every window holds the whole sequence; consecutive windows catch consecutive transmissions.
    for pair in run.truths.windows(2) {
        assert_eq!(pair[1].period_index, pair[0].period_index + 1);
    }
    assert!(run.truths.iter().all(|t| t.sequence_inside));

    // Accuracy.
    let errors: Vec<f64> = run
        .reports
        .iter()
        .zip(&run.truths)
        .map(|(r, t)| {
            r.record
                .fix
                .position_m
                .map_or(f64::INFINITY, |p| distance(p, t.position_m))
        })
        .collect();
    // The target: 99 % of the fixes within 10 cm of the truth.
    let within = errors.iter().filter(|&&e| e <= 0.10).count();
    let mut sorted = errors.clone();
    sorted.sort_by(f64::total_cmp);
    eprintln!(
        "fixes within 10 cm: {within}/{cycles}; median {:.3} m, 99th percentile {:.3} m, worst {:.3} m",
        sorted[sorted.len() / 2],
        sorted[sorted.len() * 99 / 100 - 1],
        sorted[sorted.len() - 1]
    );
    assert!(within * 100 >= 99 * cycles as usize, "{within}/{cycles} within 10 cm");

    // The filter's track, beside each fix: every cycle has one, as accurate, its gate quiet.
    let mut filtered: Vec<f64> = run
        .reports
        .iter()
        .zip(&run.truths)
        .map(|(r, t)| {
            let track = r.record.track.as_ref().expect("a track every cycle");
            distance(track.position_m, t.position_m)
        })
        .collect();
    filtered.sort_by(f64::total_cmp);
    let filtered_within = filtered.iter().filter(|&&e| e <= 0.10).count();
    eprintln!(
        "filtered within 10 cm: {filtered_within}/{cycles}; median {:.3} m (single {:.3} m), worst {:.3} m",
        filtered[filtered.len() / 2],
        sorted[sorted.len() / 2],
        filtered[filtered.len() - 1]
    );
    assert!(filtered_within * 100 >= 99 * cycles as usize);
    assert_eq!(run.lines[0]["track"]["verdict"], "initialised");
    assert!(run.lines[1..].iter().all(|l| l["track"]["reinitialised"] == false));

    // The clock: the tracker learns the 50 ppm drift and the offset.
    let last = &run.reports.last().unwrap().record;
    assert!((last.clock.drift_ppm - 50.0).abs() < 2.0, "{:?}", last.clock);
    let true_error = run.truths.last().unwrap().clock_error_s;
    assert!(
        (last.clock.offset_s - true_error).abs() < 2e-4,
        "{:?} vs {true_error}",
        last.clock
    );

    // Commands: every one classified right, none invented.
    for (r, t) in run.reports.iter().zip(&run.truths) {
        assert_eq!(
            r.record.fix.command.map(|c| c.command),
            t.command,
            "cycle {}",
            r.record.cycle
        );
    }
    assert!(run.truths.iter().filter(|t| t.command.is_some()).count() >= 45);
    for line in &run.lines {
        assert!(
            line["clock"]["drift_ppm"].is_number() && line["fins"]["tail"].is_boolean(),
            "{line}"
        );
        assert_eq!(line["class"], "FIX");
        // A clock that is right tracks from its first window: acquisition never searches.
        assert_eq!(line["state"], "tracking", "{line}");
        assert_eq!(line["clock"]["period_ambiguous"], false, "{line}");
    }

    // The pins follow the state machine fed with the detected commands, and no fin moves in a
    // cycle without a command (every command's run ends before the next window).
    let config = Config::default();
    let commands: Vec<(f64, FinCommand)> = run
        .reports
        .iter()
        .filter_map(|r| {
            r.record
                .fix
                .command
                .map(|c| (r.window.opens_local_s + config.capture.window_s, c.command))
        })
        .collect();
    let mut machine = FinStateMachine::new(&config.fins);
    let mut next_command = commands.iter().peekable();
    let mut levels = FinLevels::OFF;
    assert!(!run.transitions.is_empty());
    // The run ends by driving every fin off, whatever the state machine says.
    let run_end = run.reports.last().unwrap().window.opens_local_s + config.capture.window_s - 1e-3;
    for t in &run.transitions {
        if t.time_s > run_end && !t.on {
            levels = FinLevels::OFF;
            continue;
        }
        while let Some(&&(at, c)) = next_command.peek() {
            if at > t.time_s + 1e-9 {
                break;
            }
            machine.command(c, at);
            next_command.next();
        }
        levels = match t.fin {
            Fin::Tail => FinLevels { tail: t.on, ..levels },
            Fin::Left => FinLevels { left: t.on, ..levels },
            Fin::Right => FinLevels { right: t.on, ..levels },
        };
        // Just after the edge: the command times here are the window ends, within a microsecond.
        let expected = machine.levels(t.time_s + 1e-3);
        assert_eq!(levels.get(t.fin), expected.get(t.fin), "transition {t:?}");
        let last_command = commands.iter().rev().find(|(at, _)| *at <= t.time_s + 1e-9);
        let (at, c) = last_command.expect("a fin moved before any command");
        assert!(
            t.time_s - at <= config.fins.command_duration_s + 1e-6,
            "{t:?} long after {at}"
        );
        if t.on {
            assert!(c.drives(t.fin), "{t:?} under {c:?}");
        }
    }
    assert_eq!(levels, FinLevels::OFF, "fins end neutral");
}

fn drifting_clock(drift_ppm: f64) -> Arc<SimClock> {
    Arc::new(
        SimClock::new(START, 0.0)
            .unwrap()
            .with_drift_ppm(drift_ppm)
            .with_offset_s(0.03),
    )
}

fn sim_run_with(clock: Arc<SimClock>, settings: SimSettings, cycles: u64) -> Run {
    let source = SimSource::new(&Config::default(), clock.clone(), settings).unwrap();
    let truths = source.truths();
    run_daemon(Config::default(), clock, Box::new(source), truths, cycles)
}

/// The schedule's promises through a clock event: consecutive windows catch later
/// transmissions, never one twice, at most one lost (re-aligned within two cycles), and every
/// window holds the whole sequence, as the daemon's records and the simulator's truths say.
fn assert_one_capture_per_period(run: &Run, label: &str) {
    assert_eq!(run.truths.len(), run.reports.len(), "{label}");
    let indices: Vec<i64> = run.truths.iter().map(|t| t.period_index).collect();
    for pair in indices.windows(2) {
        assert!(pair[1] > pair[0], "{label}: two captures in one period: {indices:?}");
        assert!(pair[1] - pair[0] <= 2, "{label}: more than one cycle lost: {indices:?}");
    }
    assert!(
        run.truths.iter().all(|t| t.sequence_inside),
        "{label}: a window missed the sequence"
    );
}

/// Every cycle a fix, and the cycle's command (if any) the one played, or none.
fn assert_fixes_and_no_wrong_command(run: &Run, label: &str) {
    assert_fixes_from_cycle(run, label, 0);
}

/// The cycles whose clock sample the filter rejected.
fn clock_rejected_cycles(run: &Run) -> Vec<u64> {
    run.reports
        .iter()
        .filter(|r| r.record.clock.rejected.is_some())
        .map(|r| r.record.cycle)
        .collect()
}

/// The same, the fixes' accuracy from cycle index `first` on.
fn assert_fixes_from_cycle(run: &Run, label: &str, first: usize) {
    for (i, (r, t)) in run.reports.iter().zip(&run.truths).enumerate() {
        let fix = &r.record.fix;
        assert!(
            i < first || fix.position_m.is_some_and(|p| distance(p, t.position_m) < 0.5),
            "{label}: cycle {}: {:?}",
            r.record.cycle,
            fix
        );
        if let Some(c) = r.record.fix.command {
            assert_eq!(Some(c.command), t.command, "{label}: cycle {}", r.record.cycle);
        }
    }
}

#[test]
fn a_clock_step_realigns_within_one_cycle_and_never_captures_twice() {
    // Manual sets by +-100 s (ten periods) and +-1e5 s (a day, 10^4 periods), and an NTP step
    // that puts the clock right.
    let step_at = START + 64.0;
    let error_before_step = 0.03 + 64.0 * 50e-6;
    let reinit_after = reinit_after();
    for delta in [100.0, -100.0, 1e5, -1e5, -error_before_step] {
        let clock = drifting_clock(50.0);
        clock.step_at_true_s(step_at, delta);
        let run = sim_run(Arc::clone(&clock), 16);
        let label = format!("step {delta} s");
        assert_eq!(*run.stop.as_ref().unwrap(), StopReason::CyclesDone);
        assert_one_capture_per_period(&run, &label);
        assert_fixes_and_no_wrong_command(&run, &label);
        let elapsed = clock.true_s() - START;
        let expected_error = 0.03 + delta + elapsed * 50e-6;
        assert!(
            (clock.now_s() - clock.true_s() - expected_error).abs() < 1e-4,
            "the step happened"
        );

        // The daemon saw the step against the monotonic clock, and the filter never learns
        // it as drift: its rate stays on the crystal's 50 ppm from the third fix on.
        let first_after = run.truths.iter().position(|t| t.window_true_s > step_at).unwrap();
        assert!((4..12).contains(&first_after), "{label}: {first_after}");
        for r in &run.reports[first_after..] {
            assert!(
                (r.record.clock.stepped_s - delta).abs() < 1e-5,
                "{label}: {:?}",
                r.record.clock
            );
        }
        for r in &run.reports[2..] {
            assert!(
                (r.record.clock.drift_ppm - 50.0).abs() < 5.0,
                "{label}: {:?}",
                r.record.clock
            );
        }
        let rejected = clock_rejected_cycles(&run);
        if delta.abs() >= 100.0 {
            // Whole periods: the transmission sits where it was in the window, the measured
            // offset does not move, nothing to reject.
            assert!(rejected.is_empty(), "{label}: rejected {rejected:?}");
        } else {
            // A real change of the offset: the filter withholds the cycles (`jump`) until it
            // restarts from the fix after `reinit_after` of them.
            let expected: Vec<u64> = (first_after..first_after + reinit_after - 1)
                .map(|c| c as u64)
                .collect();
            assert_eq!(rejected, expected, "{label}");
            for r in &run.reports[first_after..first_after + reinit_after - 1] {
                match r.record.clock.rejected {
                    Some(ClockRejection::Jump { residual_s, .. }) => {
                        assert!((residual_s - delta).abs() < 1e-3, "{label}: {residual_s}")
                    }
                    other => panic!("{label}: {other:?}"),
                }
            }
        }
        let last = &run.reports.last().unwrap().record.clock;
        let true_error = run.truths.last().unwrap().clock_error_s;
        let whole_periods = (delta / 10.0).round() * 10.0;
        assert!(
            (last.offset_s - (true_error - whole_periods)).abs() < 2e-4,
            "{label}: {last:?} vs {true_error}"
        );
    }
}

#[test]
fn a_receiver_drifting_500_ppm_keeps_every_window_on_the_sequence() {
    // Ten times the drift of the other runs: 5 ms a period, 0.5 s in a thousand seconds.
    let clock = drifting_clock(500.0);
    let cycles = 40;
    let run = sim_run(Arc::clone(&clock), cycles);
    assert_eq!(*run.stop.as_ref().unwrap(), StopReason::CyclesDone);
    assert_one_capture_per_period(&run, "500 ppm");
    // Until the filter has the drift (two cycles), the sequence's last chirp sits 14 samples
    // (43 cm of range) off its nominal stagger, and the first fixes are off by as much: their
    // accuracy is not asserted; their commands are. The filter models the wrong hint, so it
    // withholds none of those cycles.
    assert_fixes_from_cycle(&run, "500 ppm", 2);
    let rejected = clock_rejected_cycles(&run);
    assert!(rejected.is_empty(), "clock rejected in cycles {rejected:?}");
    let last = &run.reports.last().unwrap().record.clock;
    assert!((last.drift_ppm - 500.0).abs() < 5.0, "{last:?}");
    let true_error = run.truths.last().unwrap().clock_error_s;
    assert!((last.offset_s - true_error).abs() < 2e-4, "{last:?} vs {true_error}");
    // Where the transmission landed in the last windows: on the pre-roll, not drifting off.
    // The correction is predicted when the cycle starts, up to a period before the
    // transmission, so the window lags by up to 500 ppm x 10 s = 5 ms.
    for t in &run.truths[cycles as usize - 10..] {
        let lead_s = t.transmission_true_s - t.window_true_s;
        assert!((lead_s - 0.5).abs() < 5e-3, "{t:?}");
    }
}

#[test]
fn a_leap_second_is_neither_a_lost_nor_a_double_capture() {
    // A UTC midnight in the middle of the run, where the transmitter repeats a second.
    let leap_utc_s = ((START + 55.0) / 10.0).floor() * 10.0;
    let settings = SimSettings {
        leap_seconds_utc_s: vec![leap_utc_s],
        commands: CommandPlan::EveryKth { k: 1 },
        ..settings()
    };
    let reinit_after = reinit_after();
    for receiver_on_ntp in [true, false] {
        let label = if receiver_on_ntp {
            "leap second, receiver on NTP too"
        } else {
            "leap second, receiver free-running"
        };
        let clock = drifting_clock(50.0);
        if receiver_on_ntp {
            // Its kernel repeats the second at the same instant.
            clock.step_at_true_s(leap_utc_s, -1.0);
        }
        let run = sim_run_with(Arc::clone(&clock), settings.clone(), 14);
        assert_eq!(*run.stop.as_ref().unwrap(), StopReason::CyclesDone);
        assert_one_capture_per_period(&run, label);
        assert_fixes_and_no_wrong_command(&run, label);
        let first_after = run
            .truths
            .iter()
            .position(|t| t.transmission_true_s > leap_utc_s)
            .unwrap();
        let rejected: Vec<usize> = (0..run.reports.len())
            .filter(|&c| run.reports[c].record.clock.rejected.is_some())
            .collect();
        for r in &run.reports[2..] {
            assert!(
                (r.record.clock.drift_ppm - 50.0).abs() < 5.0,
                "{label}: {:?}",
                r.record.clock
            );
        }
        if receiver_on_ntp {
            // Both clocks repeated the second: nothing moved between them, except in the
            // capture the receiver's step fell into (the leap is at a period's start, so one
            // always does): it holds its transmission a second late (and not its command chirp),
            // a cycle the filter withholds once.
            let window_s = Config::default().capture.window_s;
            let spanning: Vec<usize> = (0..run.truths.len())
                .filter(|&c| (0.0..window_s).contains(&(leap_utc_s - run.truths[c].window_true_s)))
                .collect();
            assert_eq!(rejected, spanning, "{label}");
            assert_eq!(spanning.len(), 1);
            let last = run.reports.last().unwrap();
            assert!((last.record.clock.stepped_s + 1.0).abs() < 1e-5);
            assert!(run.reports[spanning[0] + 1..]
                .iter()
                .all(|r| r.record.fix.command.is_some()));
        } else {
            // The transmissions come a second late: withheld (`jump`) until `reinit_after`
            // fixes agree, then the window follows them and the command chirps are back.
            let expected: Vec<usize> = (first_after..first_after + reinit_after - 1).collect();
            assert_eq!(rejected, expected, "{label}");
            let moved = first_after + reinit_after;
            let r = &run.reports[moved].record.clock;
            assert!(
                (r.correction_s - run.reports[moved - 1].record.clock.correction_s - 1.0).abs() < 1e-3,
                "{r:?}"
            );
            assert!(run.reports[moved..].iter().all(|r| r.record.fix.command.is_some()));
            assert_eq!(run.reports.last().unwrap().record.clock.stepped_s, 0.0);
        }
        eprintln!(
            "{label}: windows {:?}; clock samples rejected in cycles {rejected:?}; commands heard {}/{}",
            run.truths
                .iter()
                .map(|t| t.period_index - run.truths[0].period_index)
                .collect::<Vec<_>>(),
            run.reports.iter().filter(|r| r.record.fix.command.is_some()).count(),
            run.reports.len()
        );
    }
}

#[test]
fn one_speaker_silent_with_a_depth_sensor_gives_depth_aided_fixes_and_none_without() {
    // The template's [depth.sim] sensor (its noise, the air's pressure), started as the binary
    // starts it under `run --sim`.
    let config = Config::default();
    let depth = config.depth.clone().unwrap();
    let silent = SimSettings {
        silent_speakers: vec![2],
        ..settings()
    };
    let cycles = 12;
    let run_with = |gauge: Option<DepthGauge>| {
        let clock = drifting_clock(50.0);
        let source = SimSource::new(&config, clock.clone(), silent.clone()).unwrap();
        let truths = source.truths();
        run_daemon_with_depth(config.clone(), clock, Box::new(source), truths, cycles, gauge)
    };
    // The robot starts at the surface, where the gauge takes the surface pressure, then dives
    // to its circle's level.
    let (surface_z, dive_z) = (config.tank.depth_m(), silent.path.centre_m[2]);
    let dives_at_s = f64::from(depth.surface_readings) / depth.sample_rate_hz;
    let sensor = SimDepthSensor::new(
        &depth,
        &config.tank,
        Box::new(move |t| if t < dives_at_s { surface_z } else { dive_z }),
    )
    .unwrap();
    let gauge = DepthGauge::start(Box::new(sensor), &depth, &config.tank).unwrap();
    let aided = run_with(Some(gauge));
    assert_eq!(*aided.stop.as_ref().unwrap(), StopReason::CyclesDone);
    let mut errors = Vec::new();
    for (line, (r, t)) in aided.lines.iter().zip(aided.reports.iter().zip(&aided.truths)) {
        assert_eq!(line["mode"], "depth_aided", "{line}");
        assert_eq!(line["state"], "tracking", "{line}");
        let p = r.record.fix.position_m.expect("a fix every cycle");
        errors.push(distance(p, t.position_m));
        assert!(r.record.track.is_some());
    }
    errors.sort_by(f64::total_cmp);
    eprintln!(
        "speaker 2 silent, depth aided: {} fixes, median {:.3} m, worst {:.3} m",
        errors.len(),
        errors[errors.len() / 2],
        errors[errors.len() - 1]
    );
    assert!(errors.iter().all(|&e| e < 0.12), "{errors:?}");

    // Without a depth three speakers give no fix, as before.
    let plain = run_with(None);
    assert!(plain.reports.iter().all(|r| r.record.fix.position_m.is_none()));
    assert!(plain
        .lines
        .iter()
        .all(|l| l["reason_code"] == "too_few_speakers" || l["state"] == "searching"));
}

/// The simulated sensor with every temperature reading replaced by `temperature_c`.
struct TemperatureOverride {
    inner: SimDepthSensor,
    temperature_c: f64,
}

impl DepthSensor for TemperatureOverride {
    fn read(&mut self) -> Result<DepthReading, DepthError> {
        let reading = self.inner.read()?;
        Ok(DepthReading {
            temperature_c: self.temperature_c,
            ..reading
        })
    }
}

#[test]
fn the_sensors_temperature_sets_the_sound_speed_each_cycle() {
    // The simulated tank's water at 10 °C (1447.3 m/s), the configuration assuming 1480.
    let mut config = Config::default();
    let depth = config.depth.as_mut().unwrap();
    depth.backend = DepthBackend::Sim;
    depth.sim.as_mut().unwrap().water_temperature_c = 10.0;
    let depth = depth.clone();
    let water_m_s = sound_speed_m_s(10.0, 0.0, 0.0);
    let cycles = 12;
    let run_with = |temperature_c: Option<f64>, with_gauge: bool| {
        let (surface_z, dive_z) = (config.tank.depth_m(), settings().path.centre_m[2]);
        let dives_at_s = f64::from(depth.surface_readings) / depth.sample_rate_hz;
        let trajectory = Box::new(move |t| if t < dives_at_s { surface_z } else { dive_z });
        let sensor = SimDepthSensor::new(&depth, &config.tank, trajectory).unwrap();
        let sensor: Box<dyn DepthSensor> = match temperature_c {
            Some(temperature_c) => Box::new(TemperatureOverride {
                inner: sensor,
                temperature_c,
            }),
            None => Box::new(sensor),
        };
        let gauge = with_gauge.then(|| DepthGauge::start(sensor, &depth, &config.tank).unwrap());
        let clock = drifting_clock(50.0);
        let source = SimSource::new(&config, clock.clone(), settings()).unwrap();
        let truths = source.truths();
        run_daemon_with_depth(config.clone(), clock, Box::new(source), truths, cycles, gauge)
    };
    let errors = |run: &Run| {
        let mut e: Vec<f64> = run
            .reports
            .iter()
            .zip(&run.truths)
            .filter_map(|(r, t)| r.record.fix.position_m.map(|p| distance(p, t.position_m)))
            .collect();
        e.sort_by(f64::total_cmp);
        e
    };

    let sensed = run_with(None, true);
    assert_eq!(*sensed.stop.as_ref().unwrap(), StopReason::CyclesDone);
    for line in &sensed.lines {
        let speed = &line["sound_speed"];
        assert_eq!(speed["source"], "water_temperature", "{line}");
        let m_s = speed["m_s"].as_f64().unwrap();
        // The sensor's 1.1 m of water add 0.02 m/s, its 0.01 °C of noise 0.04.
        assert!((m_s - water_m_s).abs() < 0.15, "{m_s} vs {water_m_s}");
        assert!((speed["temperature_c"].as_f64().unwrap() - 10.0).abs() < 0.05, "{line}");
    }
    let sensed_errors = errors(&sensed);
    // Without the gauge the configured 1480 m/s locates the 1447 m/s tank, 2.2 % off.
    let configured = run_with(None, false);
    assert!(configured
        .lines
        .iter()
        .all(|l| l["sound_speed"]["source"] == "configured"));
    let configured_errors = errors(&configured);
    // A temperature that is not a number: the configured speed, and the record says why.
    let rejected = run_with(Some(f64::NAN), true);
    for line in &rejected.lines {
        let speed = &line["sound_speed"];
        assert_eq!(speed["source"], "temperature_rejected", "{line}");
        assert_eq!(speed["m_s"], 1480.0, "{line}");
        assert!(speed.get("temperature_c").is_none(), "NaN is not written: {line}");
    }
    let median = |e: &[f64]| e[e.len() / 2];
    eprintln!(
        "tank at 10 °C: {} fixes at the sensor's {water_m_s:.1} m/s, median {:.4} m, worst {:.4} m; \
         {} at the configured 1480 m/s without the sensor, median {:.4} m, worst {:.4} m",
        sensed_errors.len(),
        median(&sensed_errors),
        sensed_errors[sensed_errors.len() - 1],
        configured_errors.len(),
        median(&configured_errors),
        configured_errors[configured_errors.len() - 1],
    );
    assert!(sensed_errors.len() >= cycles as usize - 1, "{sensed_errors:?}");
    assert!(sensed_errors.iter().all(|&e| e < 0.03), "{sensed_errors:?}");
    assert!(median(&configured_errors) > median(&sensed_errors) + 0.01);
    // The filter's track follows the sensed speed's fixes.
    let last = sensed.reports.last().unwrap();
    let track = last.record.track.as_ref().expect("a track");
    assert!(distance(track.position_m, sensed.truths.last().unwrap().position_m) < 0.05);
}

/// A source that panics on its third capture: a bug inside one cycle.
struct PanicsOnThird {
    inner: SimSource,
    captures: usize,
}

impl AudioSource for PanicsOnThird {
    fn capture(&mut self, window: &CaptureWindow, out: &mut Vec<f32>) -> Result<CaptureReport, AudioError> {
        self.captures += 1;
        assert!(self.captures < 3, "injected fault in capture {}", self.captures);
        self.inner.capture(window, out)
    }
    fn describe(&self) -> String {
        "panicking source".into()
    }
}

#[test]
fn a_panic_in_a_cycle_turns_the_fins_off_and_ends_the_run_with_an_error() {
    let clock = Arc::new(SimClock::new(START, 0.0).unwrap());
    let every = SimSettings {
        commands: CommandPlan::EveryKth { k: 1 },
        ..settings()
    };
    // Commands of 12 s, longer than a period: one is running when the panic strikes.
    let text = DEFAULT_TOML.replace("command_duration_s = 5.0", "command_duration_s = 12.0");
    let config = Config::from_toml_str(&text, "long commands").unwrap();
    assert_eq!(config.fins.command_duration_s, 12.0);
    let inner = SimSource::new(&config, clock.clone(), every).unwrap();
    let truths = inner.truths();
    let period_s = config.schedule.period_s;
    let run = run_daemon(
        config,
        clock,
        Box::new(PanicsOnThird { inner, captures: 0 }),
        truths,
        10,
    );
    match run.stop {
        Err(DaemonError::Panicked { cycle, message }) => {
            assert_eq!(cycle, 2);
            assert!(message.contains("injected fault"), "{message}");
        }
        other => panic!("expected a panic error, got {other:?}"),
    }
    assert_eq!(run.lines.len(), 2, "the completed cycles' lines are kept");
    // The second cycle's command was running when the third cycle panicked (at its window's
    // opening, on this instant clock); all is off at that same instant.
    let last = run.transitions.last().unwrap();
    assert!(!last.on);
    let panicked_at_s = run.reports[1].window.opens_local_s + period_s;
    // Every fin oscillates at 1 Hz or faster: a fin went on in the last second, so the command
    // was running.
    assert!(run.transitions.iter().any(|t| t.on && t.time_s > panicked_at_s - 1.0));
    let safe_after_s = last.time_s - panicked_at_s;
    assert!(safe_after_s.abs() < 1e-5, "fins safe {safe_after_s} s after the panic");
    eprintln!(
        "panic in cycle 2: fins low {:.6} s (simulated) after it",
        safe_after_s.abs()
    );
    let mut on = FinLevels::OFF;
    for t in &run.transitions {
        match t.fin {
            Fin::Tail => on.tail = t.on,
            Fin::Left => on.left = t.on,
            Fin::Right => on.right = t.on,
        }
    }
    assert_eq!(on, FinLevels::OFF);
}

/// The daemon over `cycles` of a robot moving at 3 mm/s along x = 3.1 m, z = 1.95 m from y = -0.7 m
/// (a circle of 2 m radius) beside S4, across the region where the four pseudoranges' two roots
/// can both lie in the water, 0.3-1 m apart (docs/PLANNER.md: magenta). `top_speed_m_s`: the
/// fish's top speed the config states (`tracking.initial_speed_sigma_m_s`); `step`: a clock
/// step (true time, s) at which the receiver clock jumps back 30 ms.
fn beside_s4(top_speed_m_s: f64, step: Option<f64>, cycles: u64) -> Run {
    let mut config = Config::default();
    config.tracking.initial_speed_sigma_m_s = top_speed_m_s;
    let sim = SimSettings {
        path: RobotCircle {
            centre_m: [1.1, -0.7, 1.95],
            radius_m: 2.0,
            period_s: 4000.0,
        },
        commands: CommandPlan::Never,
        ..SimSettings::default()
    };
    let clock = drifting_clock(20.0);
    if let Some(at_true_s) = step {
        clock.step_at_true_s(at_true_s, -0.03);
    }
    let source = SimSource::new(&config, clock.clone(), sim).unwrap();
    let truths = source.truths();
    run_daemon(config, clock, Box::new(source), truths, cycles)
}

/// The cycles whose results line says `ambiguous`.
fn ambiguous_cycles(run: &Run) -> Vec<usize> {
    (0..run.lines.len())
        .filter(|&c| run.lines[c]["reason_code"] == "ambiguous")
        .collect()
}

/// The fix of `cycle` is within its 95 % radii of the truth.
fn fix_covers_truth(run: &Run, cycle: usize) -> bool {
    let fix = &run.reports[cycle].record.fix;
    let (Some(p), Some(e)) = (fix.position_m, fix.error_m.as_ref()) else {
        return false;
    };
    let t = run.truths[cycle].position_m;
    (p[0] - t[0]).hypot(p[1] - t[1]) <= e.horizontal_95 && (p[2] - t[2]).abs() <= e.vertical_95
}

#[test]
fn four_speakers_two_roots_in_the_water_are_settled_by_the_track_when_it_reaches_one() {
    let cycles = 34;
    // The template's top speed, 0.3 m/s: over a 10 s period the fish can be 3 m from the
    // track, which reaches both roots; the fix is refused as ambiguous.
    let fast = beside_s4(0.3, None, cycles);
    let ambiguous = ambiguous_cycles(&fast);
    eprintln!("top speed 0.3 m/s: ambiguous in cycles {ambiguous:?}");
    assert!(!ambiguous.is_empty(), "the path crosses the ambiguous region");
    for &c in &ambiguous {
        let reason = fast.lines[c]["reason"].as_str().unwrap();
        assert!(reason.contains("two solutions"), "{reason}");
        assert_eq!(
            fast.lines[c]["track"]["verdict"], "updated",
            "the track went on: {}",
            fast.lines[c]
        );
    }
    // A robot known to move at most 1 cm/s: the track's position, within its 95 % sphere plus
    // 10 cm, reaches the right root alone, and those cycles are fixes covering the truth.
    let slow = beside_s4(0.01, None, cycles);
    assert!(ambiguous_cycles(&slow).is_empty(), "{:?}", ambiguous_cycles(&slow));
    for &c in &ambiguous {
        assert!(fix_covers_truth(&slow, c), "cycle {c}: {}", slow.lines[c]);
    }
    // Elsewhere the hint changes nothing: the same cycles are fixes, at the same place (within
    // millimetres: the slower fish's filter hints a slightly different sample clock).
    for c in (0..cycles as usize).filter(|c| !ambiguous.contains(c)) {
        let (a, b) = (&fast.reports[c].record.fix, &slow.reports[c].record.fix);
        assert_eq!(a.reason_code, b.reason_code, "cycle {c}");
        if let (Some(p), Some(q)) = (a.position_m, b.position_m) {
            assert!(distance(p, q) < 0.01, "cycle {c}: {p:?} vs {q:?}");
        }
    }
}

#[test]
fn a_track_withheld_after_a_clock_step_settles_no_ambiguity() {
    let cycles = 34;
    let slow = beside_s4(0.01, None, cycles);
    let settled = ambiguous_cycles(&beside_s4(0.3, None, cycles));
    let first = *settled.first().expect("the path crosses the ambiguous region");
    assert!(fix_covers_truth(&slow, first));
    // The clock jumps 30 ms back just before the window before: that cycle's pseudoranges
    // all move by 44 m, the filter withholds it, and its track settles nothing next cycle.
    let step_at = slow.truths[first - 1].window_true_s - 1.0;
    let stepped = beside_s4(0.01, Some(step_at), cycles);
    let before = &stepped.lines[first - 1];
    assert_eq!(before["track"]["verdict"], "withheld", "{before}");
    assert_eq!(
        stepped.lines[first]["reason_code"], "ambiguous",
        "{}",
        stepped.lines[first]
    );
    // The restarted track settles nothing until its gate has passed a cycle.
    let restarted = (first..cycles as usize)
        .find(|&c| stepped.lines[c]["track"]["verdict"] == "reinitialised")
        .expect("the track restarts from the next fix");
    eprintln!(
        "clock step before cycle {}: ambiguous {:?}, restarted at {restarted}",
        first - 1,
        ambiguous_cycles(&stepped)
    );
    for &c in settled.iter().filter(|&&c| c > restarted) {
        let updated_since = (restarted + 1..c).any(|k| stepped.lines[k]["track"]["verdict"] == "updated");
        assert_eq!(
            stepped.lines[c]["reason_code"] == "ambiguous",
            !updated_since,
            "cycle {c}"
        );
    }
}
