//! Faults injected into the whole daemon loop on the simulated clock and tank: the real
//! [`Daemon`], the real simulated source wrapped by a fault injector (a device that is missing
//! at start, vanishes and comes back, overruns, reads short), and results logs that cannot be
//! written. Each test asserts what the records say, that the loop goes on, that fixes resume,
//! and how long the fins take to reach their safe state (all low) after the fault.

mod common;

use std::path::Path;
use std::sync::{Arc, Mutex};

use fishloc::config::{distance, Config, DEFAULT_TOML};
use fishloc::core::pipeline::Status;
use fishloc::core::protocol::Fin;
use fishloc::robot::audio::deferred::{DeferredSource, Opener};
use fishloc::robot::audio::{AudioError, AudioSource, CaptureReport, CaptureWindow};
use fishloc::robot::clock::{Clock, SimClock};
use fishloc::robot::daemon::{CycleReport, Daemon, DaemonParts, StopReason};
use fishloc::robot::fins::{FinLevels, PinTransition, SharedFins, SimFins};
use fishloc::robot::notify::NullNotifier;
use fishloc::robot::sink::{JsonlFile, ResultSink, SinkError};
use fishloc::sim::source::{CaptureTruth, CommandPlan, SimSettings, SimSource};

const START: f64 = 1_797_000_003.3;

/// A command every period, so fins are busy when a fault strikes.
fn every_period() -> SimSettings {
    SimSettings {
        commands: CommandPlan::EveryKth { k: 1 },
        ..SimSettings::default()
    }
}

/// The default config, or one whose commands run 12 s: longer than a period, so a command is
/// still running when the next window opens.
fn config(long_commands: bool) -> Config {
    if !long_commands {
        return Config::default();
    }
    let text = DEFAULT_TOML.replace("command_duration_s = 5.0", "command_duration_s = 12.0");
    assert_ne!(text, DEFAULT_TOML);
    Config::from_toml_str(&text, "long commands").unwrap()
}

fn clock() -> Arc<SimClock> {
    Arc::new(
        SimClock::new(START, 0.0)
            .unwrap()
            .with_drift_ppm(50.0)
            .with_offset_s(0.03),
    )
}

/// What the injector does at one capture.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    /// The device is gone: the capture fails at once, as ALSA's does while its stream is down.
    Vanished,
    /// The capture works; the source counts this many more overruns.
    Overruns(u64),
    /// The source reports only this many frames; the rest of the buffer holds loud noise.
    Short(usize),
    /// The source reports the whole window but delivers only half of it.
    ReportsMoreThanItWrote,
}

/// The real simulated tank, with faults at chosen captures (0-based).
struct FaultySource {
    inner: SimSource,
    faults: Vec<(usize, Fault)>,
    captures: usize,
    overruns: u64,
}

impl FaultySource {
    fn new(config: &Config, clock: &Arc<SimClock>, settings: SimSettings, faults: Vec<(usize, Fault)>) -> FaultySource {
        FaultySource {
            inner: SimSource::new(config, Arc::clone(clock), settings).unwrap(),
            faults,
            captures: 0,
            overruns: 0,
        }
    }
}

impl AudioSource for FaultySource {
    fn capture(&mut self, window: &CaptureWindow, out: &mut Vec<f32>) -> Result<CaptureReport, AudioError> {
        let index = self.captures;
        self.captures += 1;
        let fault = self.faults.iter().find(|(at, _)| *at == index).map(|(_, f)| *f);
        if fault == Some(Fault::Vanished) {
            out.clear();
            return Err(AudioError::Device {
                device: "sim-mic".into(),
                reason: "the device disappeared (injected)".into(),
            });
        }
        let mut report = self.inner.capture(window, out)?;
        match fault {
            Some(Fault::Overruns(n)) => self.overruns += n,
            Some(Fault::Short(frames)) => {
                let mut state = 0x2545_f491_4f6c_dd1d_u64;
                for v in &mut out[frames * report.channels..] {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    *v = ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 1.6;
                }
                report.frames = frames;
            }
            Some(Fault::ReportsMoreThanItWrote) => out.truncate(out.len() / 2),
            Some(Fault::Vanished) | None => {}
        }
        report.overruns = self.overruns;
        Ok(report)
    }

    fn describe(&self) -> String {
        "simulated tank with injected faults".into()
    }
}

struct Run {
    reports: Vec<CycleReport>,
    truths: Vec<CaptureTruth>,
    transitions: Vec<PinTransition>,
    stop: StopReason,
}

fn run(
    config: Config,
    clock: &Arc<SimClock>,
    source: Box<dyn AudioSource>,
    truths: fishloc::sim::source::TruthLog,
    sink: Box<dyn ResultSink>,
    cycles: u64,
) -> Run {
    let sim_fins = SimFins::new(clock.clone());
    let mut daemon = Daemon::new(DaemonParts {
        config,
        clock: clock.clone(),
        source,
        sink,
        outputs: Vec::new(),
        fins: SharedFins::new(sim_fins.clone()),
        notifier: Arc::new(NullNotifier),
        clock_runs_by_itself: false,
    })
    .unwrap();
    let mut reports = Vec::new();
    let stop = daemon
        .run(&|| false, Some(cycles), &mut |r| reports.push(r.clone()))
        .unwrap();
    Run {
        reports,
        truths: truths.all(),
        transitions: sim_fins.transitions(),
        stop,
    }
}

fn results_log(dir: &Path) -> (Box<dyn ResultSink>, std::path::PathBuf) {
    let path = dir.join("results.jsonl");
    (Box::new(JsonlFile::open(&path).unwrap()), path)
}

fn lines(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The fin levels just after `t` (clock s).
fn levels_at(transitions: &[PinTransition], t: f64) -> FinLevels {
    let mut levels = FinLevels::OFF;
    for tr in transitions.iter().filter(|tr| tr.time_s <= t) {
        match tr.fin {
            Fin::Tail => levels.tail = tr.on,
            Fin::Left => levels.left = tr.on,
            Fin::Right => levels.right = tr.on,
        }
    }
    levels
}

/// Simulated time from `fault_s` to the last pin change before `until_s`, after which every
/// fin stays low (0 when none changes: they already were).
fn time_to_safe_s(transitions: &[PinTransition], fault_s: f64, until_s: f64) -> f64 {
    let last = transitions.iter().rfind(|t| t.time_s >= fault_s && t.time_s < until_s);
    let safe_s = last.map_or(fault_s, |t| t.time_s);
    assert_eq!(levels_at(transitions, safe_s), FinLevels::OFF, "a fin stayed on");
    safe_s - fault_s
}

fn assert_capture_failure(report: &CycleReport, contains: &str) {
    let fix = &report.record.fix;
    assert_eq!(fix.status, Status::NoSignal, "cycle {}", report.record.cycle);
    assert_eq!(
        fix.reason_code.as_deref(),
        Some("capture"),
        "cycle {}",
        report.record.cycle
    );
    let reason = fix.reason.as_deref().unwrap_or_default();
    assert!(reason.contains(contains), "cycle {}: {reason}", report.record.cycle);
    assert!(fix.position_m.is_none() && report.record.fix.command.is_none());
}

/// A fix where the robot is. Accuracy is measured elsewhere (`fishloc eval`, `daemon_sim`);
/// this only tells a fix of the real window from one of something else.
fn is_fix_near_truth(report: &CycleReport, truth: &CaptureTruth) -> bool {
    report
        .record
        .fix
        .position_m
        .is_some_and(|p| report.record.fix.status == Status::Fix && distance(p, truth.position_m) < 0.5)
}

#[test]
fn a_device_missing_at_start_is_opened_with_back_off_while_the_daemon_runs() {
    let config = config(false);
    let clock = clock();
    let appears_at_true_s = START + 150.0;
    let attempts_at = Arc::new(Mutex::new(Vec::new()));
    let sim = SimSource::new(&config, Arc::clone(&clock), every_period()).unwrap();
    let truths = sim.truths();
    let opener: Opener = {
        let (clock, attempts_at) = (Arc::clone(&clock), Arc::clone(&attempts_at));
        let mut sim = Some(sim);
        Box::new(move || {
            attempts_at.lock().unwrap().push(clock.now_s());
            if clock.true_s() < appears_at_true_s {
                return Err(AudioError::Device {
                    device: "sim-mic".into(),
                    reason: "no such capture device (injected)".into(),
                });
            }
            Ok(Box::new(sim.take().expect("opened twice")) as Box<dyn AudioSource>)
        })
    };
    let backoff_max_s = config.audio.reopen_backoff_max_s;
    let source = DeferredSource::open(
        "sim-mic".into(),
        clock.clone(),
        std::time::Duration::from_secs_f64(backoff_max_s),
        opener,
    );
    let dir = tempfile::tempdir().unwrap();
    let (sink, log) = results_log(dir.path());
    let cycles = 40;
    let run = run(config.clone(), &clock, Box::new(source), truths, sink, cycles);
    assert_eq!(run.stop, StopReason::CyclesDone);
    assert_eq!(
        run.reports.len(),
        cycles as usize,
        "every cycle completes (and feeds the watchdogs)"
    );
    assert_eq!(lines(&log).len(), cycles as usize);

    let first_capture = run
        .reports
        .iter()
        .position(|r| r.record.fix.reason_code.as_deref() != Some("capture"))
        .expect("the device never opened");
    for r in &run.reports[..first_capture - 1] {
        assert_capture_failure(r, "no such capture device (injected)");
        assert!(r
            .record
            .fix
            .reason
            .as_deref()
            .unwrap()
            .contains("retrying with back-off"));
    }
    assert_capture_failure(&run.reports[first_capture - 1], "has just opened");
    // From the first window after it opened, every cycle is a fix again.
    assert_eq!(run.truths.len(), run.reports.len() - first_capture);
    for (r, t) in run.reports[first_capture..].iter().zip(&run.truths) {
        assert!(is_fix_near_truth(r, t), "cycle {}: {:?}", r.record.cycle, r.record.fix);
    }
    // Attempts back off: their gaps grow and never exceed the bound by more than a period.
    let attempts = attempts_at.lock().unwrap().clone();
    let gaps: Vec<f64> = attempts.windows(2).map(|w| w[1] - w[0]).collect();
    assert!(gaps.windows(2).all(|g| g[1] >= g[0] - 1e-3), "{gaps:?}");
    assert!(
        gaps.iter().any(|&g| g > config.schedule.period_s + 1.0),
        "no back-off: {gaps:?}"
    );
    let period = config.schedule.period_s;
    assert!(gaps.iter().all(|&g| g <= backoff_max_s + period + 1e-3), "{gaps:?}");
    // Opened within back-off + a period of appearing; the next window was captured.
    let appeared_local = clock.local_at_true_s(appears_at_true_s);
    let opened_s = *attempts.last().unwrap();
    let first_window_s = run.reports[first_capture].window.opens_local_s;
    eprintln!(
        "device missing at start: {} attempts, gaps {gaps:.1?} s; opened {:.1} s after it appeared, \
         first fix {:.1} s after it appeared",
        attempts.len(),
        opened_s - appeared_local,
        first_window_s + config.capture.window_s - appeared_local
    );
    assert!(opened_s - appeared_local <= backoff_max_s + period);
    assert!(first_window_s - opened_s <= period + 1e-6);
    // No command was heard while deaf: no fin moved before the first capture.
    assert!(
        run.transitions.iter().all(|t| t.time_s > first_window_s),
        "{:?}",
        run.transitions.first()
    );
}

#[test]
fn a_device_that_vanishes_mid_run_and_returns_fails_its_cycles_and_the_fins_go_safe() {
    let outage = 5..9usize;
    for long_commands in [false, true] {
        let config = config(long_commands);
        let clock = clock();
        let faults = outage.clone().map(|k| (k, Fault::Vanished)).collect();
        let source = FaultySource::new(&config, &clock, every_period(), faults);
        let truths = source.inner.truths();
        let dir = tempfile::tempdir().unwrap();
        let (sink, log) = results_log(dir.path());
        let cycles = 16;
        let run = run(config.clone(), &clock, Box::new(source), truths, sink, cycles);
        assert_eq!(run.stop, StopReason::CyclesDone);
        assert_eq!(run.reports.len(), cycles as usize);
        let lines = lines(&log);
        assert_eq!(lines.len(), cycles as usize);

        // The truths hold only the captures that happened.
        let captured: Vec<&CycleReport> = run
            .reports
            .iter()
            .filter(|r| !outage.contains(&(r.record.cycle as usize)))
            .collect();
        assert_eq!(captured.len(), run.truths.len());
        for (r, t) in captured.iter().zip(&run.truths) {
            assert!(is_fix_near_truth(r, t), "cycle {}: {:?}", r.record.cycle, r.record.fix);
            assert_eq!(
                r.record.fix.command.map(|c| c.command),
                t.command,
                "cycle {}",
                r.record.cycle
            );
        }
        for k in outage.clone() {
            assert_capture_failure(&run.reports[k], "the device disappeared (injected)");
            assert_eq!(lines[k]["status"], "no_signal");
            assert_eq!(lines[k]["reason_code"], "capture");
        }
        // Windows stay one per period through the outage.
        for pair in run.reports.windows(2) {
            let step = pair[1].window.period_index - pair[0].window.period_index;
            assert_eq!(step, 1, "cycle {}", pair[1].record.cycle);
        }

        // Fins: the command running at the fault runs out as usual, then they stay low until a
        // command is heard again after the device returns.
        let fault_s = run.reports[outage.start].window.opens_local_s;
        let back_s = run.reports[outage.end].window.opens_local_s;
        let safe_after_s = time_to_safe_s(&run.transitions, fault_s, back_s);
        // The command heard last, at the end of the window before the outage, runs out.
        let last_command_s = run.reports[outage.start - 1].window.opens_local_s + config.capture.window_s;
        let remaining_s = (last_command_s + config.fins.command_duration_s - fault_s).max(0.0);
        assert!(safe_after_s <= remaining_s + 1e-6, "{safe_after_s} vs {remaining_s}");
        // The slowest fin oscillates at 1 Hz: its last pulse ends within a second of the run's end.
        assert!(safe_after_s >= remaining_s - 1.0, "{safe_after_s} vs {remaining_s}");
        assert_eq!(levels_at(&run.transitions, back_s), FinLevels::OFF);
        eprintln!(
            "device vanished for {} cycles (commands of {} s): fins low for good {safe_after_s:.3} s after the \
             fault (the running command had {remaining_s:.3} s left); fixes again from the first window after it returned",
            outage.len(),
            config.fins.command_duration_s
        );
    }
}

#[test]
fn overruns_reach_the_results_line_and_a_failed_capture_keeps_the_count() {
    let config = config(false);
    let clock = clock();
    let faults = vec![
        (2, Fault::Overruns(3)),
        (5, Fault::Overruns(1)),
        (6, Fault::Vanished),
        (8, Fault::Overruns(2)),
    ];
    let source = FaultySource::new(&config, &clock, every_period(), faults);
    let truths = source.inner.truths();
    let dir = tempfile::tempdir().unwrap();
    let (sink, log) = results_log(dir.path());
    let run = run(config, &clock, Box::new(source), truths, sink, 10);
    let expected = [0, 0, 3, 3, 3, 4, 4, 4, 6, 6];
    let got: Vec<u64> = run.reports.iter().map(|r| r.record.xruns).collect();
    assert_eq!(got, expected);
    let logged: Vec<u64> = lines(&log).iter().map(|l| l["xruns"].as_u64().unwrap()).collect();
    assert_eq!(logged, expected);
    // An overrun outside the window (counted, data intact) does not cost the fix.
    for k in [2, 5, 8] {
        assert_eq!(run.reports[k].record.fix.status, Status::Fix, "cycle {k}");
    }
    assert_capture_failure(&run.reports[6], "disappeared");
}

#[test]
fn a_short_read_is_located_on_what_it_holds_never_on_the_rest_of_the_buffer() {
    let config = config(false);
    let fs = config.sample_rate_hz as usize;
    let clock = clock();
    // 1.5 s holds the whole sequence (the last chirp ends ~1.32 s in) but not the command chirp
    // (~1.7 s in); 0.9 s holds two chirps at most.
    let faults = vec![
        (1, Fault::Short(0)),
        (3, Fault::Short(1)),
        (5, Fault::Short(fs * 9 / 10)),
        (7, Fault::Short(fs * 3 / 2)),
        (9, Fault::ReportsMoreThanItWrote),
    ];
    let source = FaultySource::new(&config, &clock, every_period(), faults);
    let truths = source.inner.truths();
    let dir = tempfile::tempdir().unwrap();
    let (sink, log) = results_log(dir.path());
    let run = run(config.clone(), &clock, Box::new(source), truths, sink, 11);
    assert_eq!(run.reports.len(), 11);
    let lines = lines(&log);
    for k in [0, 2, 4, 6, 8, 10] {
        assert!(is_fix_near_truth(&run.reports[k], &run.truths[k]), "cycle {k}");
        assert!(run.reports[k].record.frames_captured.is_none());
        assert!(lines[k].get("frames_captured").is_none());
    }
    assert_capture_failure(&run.reports[1], "no audio frames");
    for (k, frames) in [(3, 1), (5, fs * 9 / 10)] {
        let r = &run.reports[k].record;
        assert_ne!(r.fix.status, Status::Fix, "cycle {k}: a fix from {frames} frames");
        assert!(r.fix.reason.is_some() && r.fix.reason_code.is_some(), "cycle {k}");
        assert_eq!(r.frames_captured, Some(frames));
        assert_eq!(lines[k]["frames_captured"], frames);
        assert!(r.fix.command.is_none());
    }
    // The 1.5 s prefix is real audio timed from its first sample: a good fix (the loud noise
    // after it would have spoilt one), and the command chirp it cut off is not invented.
    let r = &run.reports[7];
    assert!(is_fix_near_truth(r, &run.truths[7]), "{:?}", r.record.fix);
    assert_eq!(r.record.frames_captured, Some(fs * 3 / 2));
    assert!(run.truths[7].command.is_some() && r.record.fix.command.is_none());
    assert_capture_failure(
        &run.reports[9],
        "reported 120000 frames of 2 channel(s) but delivered 120000 samples",
    );
}

/// A results log that fails for some cycles, then recovers (the lines in between are lost,
/// and only those).
struct FailingSink {
    inner: JsonlFile,
    writes: usize,
    failing: std::ops::Range<usize>,
}

impl ResultSink for FailingSink {
    fn write_line(&mut self, line: &str) -> Result<(), SinkError> {
        let index = self.writes;
        self.writes += 1;
        if self.failing.contains(&index) {
            return Err(SinkError::Write {
                path: self.inner.path().to_path_buf(),
                cause: std::io::Error::from_raw_os_error(28), // ENOSPC
            });
        }
        self.inner.write_line(line)
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

#[test]
fn an_unwritable_results_log_changes_nothing_but_the_log() {
    let full = Path::new("/dev/full");
    if !full.exists() {
        eprintln!("SKIPPED: no /dev/full");
        return;
    }
    let cycles = 12;
    let config = config(true);
    let run_with = |sink: Box<dyn ResultSink>| {
        let clock = clock();
        let source = FaultySource::new(&config, &clock, every_period(), Vec::new());
        let truths = source.inner.truths();
        run(config.clone(), &clock, Box::new(source), truths, sink, cycles)
    };
    let dir = tempfile::tempdir().unwrap();
    let (sink, _) = results_log(dir.path());
    let good = run_with(sink);
    let on_full_disk = run_with(Box::new(JsonlFile::open(full).unwrap()));
    let log = dir.path().join("flaky.jsonl");
    let flaky = run_with(Box::new(FailingSink {
        inner: JsonlFile::open(&log).unwrap(),
        writes: 0,
        failing: 3..7,
    }));
    for faulty in [&on_full_disk, &flaky] {
        assert_eq!(faulty.stop, StopReason::CyclesDone);
        assert_eq!(faulty.reports.len(), cycles as usize);
        // The same fixes, commands and fin levels, pin change for pin change.
        assert_eq!(faulty.transitions, good.transitions);
        for (a, b) in faulty.reports.iter().zip(&good.reports) {
            assert_eq!(a.record.fix, b.record.fix);
            assert_eq!(a.record.fix.command, b.record.fix.command);
            assert_eq!(a.record.fins, b.record.fins);
            assert_eq!(a.window, b.window);
        }
    }
    assert!(good.reports.iter().all(|r| r.sink_error.is_none()));
    for r in &on_full_disk.reports {
        let e = r.sink_error.as_deref().expect("a write to /dev/full succeeded");
        assert!(e.contains("/dev/full") && e.contains("No space left on device"), "{e}");
    }
    let failed: Vec<u64> = flaky
        .reports
        .iter()
        .filter(|r| r.sink_error.is_some())
        .map(|r| r.record.cycle)
        .collect();
    assert_eq!(failed, [3, 4, 5, 6]);
    let kept: Vec<u64> = lines(&log).iter().map(|l| l["cycle"].as_u64().unwrap()).collect();
    assert_eq!(kept, [0, 1, 2, 7, 8, 9, 10, 11]);
}

#[test]
fn fishloc_run_on_a_full_disk_says_so_on_stderr_and_keeps_running() {
    if !Path::new("/dev/full").exists() {
        eprintln!("SKIPPED: no /dev/full");
        return;
    }
    let output = common::fishloc()
        .args(["run", "--sim", "--cycles", "3", "--results", "/dev/full"])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let cycles: Vec<&str> = stdout.lines().filter(|l| l.starts_with('#')).collect();
    assert_eq!(cycles.len(), 3, "{stdout}");
    for line in &cycles {
        assert!(
            line.contains("at (") && line.contains("[results log: results log /dev/full: cannot write a line"),
            "{line}"
        );
    }
    let complaints = stderr
        .lines()
        .filter(|l| l.contains("results log /dev/full: cannot write a line: No space left on device"))
        .count();
    assert_eq!(complaints, 3, "{stderr}");
}
