//! Acquisition through the whole daemon on the simulated tank: a receiver clock off by more
//! than the capture window's slack at start, or stepped mid-run, is found by a search window
//! and tracked again, and a command heard while searching moves no fin.

mod common;

use std::sync::Arc;

use fishloc::config::{distance, Config};
use fishloc::robot::acquisition::AcquisitionState;
use fishloc::robot::clock::SimClock;
use fishloc::robot::daemon::{CycleReport, Daemon, DaemonParts, StopReason};
use fishloc::robot::fins::{PinTransition, SharedFins, SimFins};
use fishloc::robot::notify::NullNotifier;
use fishloc::robot::sink::JsonlFile;
use fishloc::sim::source::{CaptureTruth, CommandPlan, SimSettings, SimSource};

const START: f64 = 1_797_000_003.3;
/// The receiver's crystal, as in the other daemon tests.
const DRIFT_PPM: f64 = 50.0;
/// Periods from the first one the transmission is audible in to the first fix of a normal
/// window, at most (the promise).
const MAX_PERIODS_TO_TRACKING: i64 = 3;

struct Run {
    reports: Vec<CycleReport>,
    truths: Vec<CaptureTruth>,
    transitions: Vec<PinTransition>,
    lines: Vec<serde_json::Value>,
}

/// Runs `cycles` on `clock` with a command in every transmission; `right_at_start` tells the
/// daemon the clock was right at start (as NTP's flag would).
fn run(clock: Arc<SimClock>, cycles: u64, right_at_start: bool) -> Run {
    let config = Config::default();
    let settings = SimSettings {
        commands: CommandPlan::EveryKth { k: 1 },
        ..SimSettings::default()
    };
    let source = SimSource::new(&config, clock.clone(), settings).unwrap();
    let truths = source.truths();
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("results.jsonl");
    let sim_fins = SimFins::new(clock.clone());
    let mut daemon = Daemon::new(DaemonParts {
        config,
        clock: clock.clone(),
        source: Box::new(source),
        sink: Box::new(JsonlFile::open(&log).unwrap()),
        outputs: Vec::new(),
        fins: SharedFins::new(sim_fins.clone()),
        notifier: Arc::new(NullNotifier),
        clock_runs_by_itself: false,
    })
    .unwrap();
    if right_at_start {
        daemon = daemon.with_clock_right_at_start();
    }
    let mut reports = Vec::new();
    let stop = daemon.run(&|| false, Some(cycles), &mut |r| reports.push(r.clone()));
    assert_eq!(stop.unwrap(), StopReason::CyclesDone);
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
    }
}

fn clock(offset_s: f64) -> Arc<SimClock> {
    Arc::new(
        SimClock::new(START, 0.0)
            .unwrap()
            .with_drift_ppm(DRIFT_PPM)
            .with_offset_s(offset_s),
    )
}

/// The transmitter's period of a true time.
fn period_of(true_s: f64) -> i64 {
    let config = Config::default();
    ((true_s - config.schedule.offset_s) / config.schedule.period_s).floor() as i64
}

/// The first period whose transmission has not ended when the window of cycle `cycle` opens
/// (true time): from then on a window of a whole period would hear it.
fn first_audible_period(run: &Run, cycle: usize) -> i64 {
    let config = Config::default();
    let sequence_s = config.commands.at_s;
    period_of(run.truths[cycle].window_true_s - sequence_s) + 1
}

/// Checks cycles `from..`: the first normal window with a fix comes within
/// [`MAX_PERIODS_TO_TRACKING`] of `audible_period`, every later cycle is a normal window with
/// a fix as accurate as a normal run's and its command the one played; the clock's offset is
/// the receiver's error modulo the period, flagged `ambiguous`. Returns the first tracking fix's
/// cycle.
fn assert_tracking_again(run: &Run, from: usize, audible_period: i64, ambiguous: bool, label: &str) -> usize {
    let config = Config::default();
    let period_s = config.schedule.period_s;
    let tracked = (from..run.reports.len())
        .find(|&c| {
            let r = &run.reports[c].record;
            r.state == AcquisitionState::Tracking && r.fix.position_m.is_some()
        })
        .unwrap_or_else(|| panic!("{label}: never tracking again: {:#?}", states(run)));
    let periods = period_of(run.truths[tracked].transmission_true_s) - audible_period;
    eprintln!(
        "{label}: tracking {periods} period(s) after the first audible one; {:?}",
        states(run)
    );
    assert!(
        periods <= MAX_PERIODS_TO_TRACKING,
        "{label}: {periods} periods: {:?}",
        states(run)
    );
    assert!(
        tracked + 2 < run.reports.len(),
        "{label}: run too short to check the tracking"
    );
    for c in tracked..run.reports.len() {
        let (r, t) = (&run.reports[c].record, &run.truths[c]);
        assert_eq!(r.state, AcquisitionState::Tracking, "{label}: cycle {c}");
        let error_m = distance(r.fix.position_m.expect("a fix"), t.position_m);
        assert!(error_m < 0.10, "{label}: cycle {c}: {error_m} m");
        assert_eq!(r.fix.command.map(|c| c.command), t.command, "{label}: cycle {c}");
        let measured = r.clock.measured_offset_s.expect("an offset");
        let error = measured - t.clock_error_s;
        let error = error - period_s * (error / period_s).round();
        assert!(
            error.abs() < 1e-4,
            "{label}: cycle {c}: {measured} vs {}",
            t.clock_error_s
        );
        assert_eq!(r.clock.period_ambiguous, ambiguous, "{label}: cycle {c}");
        assert!(r.clock.rejected.is_none(), "{label}: cycle {c}: {:?}", r.clock);
    }
    tracked
}

fn states(run: &Run) -> Vec<(AcquisitionState, &str)> {
    run.reports
        .iter()
        .map(|r| (r.record.state, r.record.fix.reason_code.as_deref().unwrap_or("fix")))
        .collect()
}

/// Search windows carry no command, though their transmissions hold one, and no fin moves
/// before the first command of a normal window.
fn assert_no_command_while_searching(run: &Run, label: &str) {
    let window_s = Config::default().capture.window_s;
    let mut searched_commands = 0;
    for (r, t) in run.reports.iter().zip(&run.truths) {
        if r.record.state == AcquisitionState::Searching {
            assert!(r.record.fix.command.is_none(), "{label}: cycle {}", r.record.cycle);
            searched_commands += usize::from(t.command.is_some() && t.sequence_inside);
        }
    }
    assert!(searched_commands > 0, "{label}: no search window held a command");
    let first_obeyed = run
        .reports
        .iter()
        .find(|r| r.record.fix.command.is_some())
        .map(|r| r.window.opens_local_s + window_s)
        .expect("a command obeyed");
    assert!(
        run.transitions.iter().all(|t| t.time_s >= first_obeyed - 1e-6),
        "{label}: a fin moved at {:?}, before the first command at {first_obeyed}",
        run.transitions.first()
    );
}

#[test]
fn a_wrong_clock_at_start_is_found_by_a_search_and_tracked() {
    for offset_s in [1.5, -1.5, 4.0, -4.0, 123.0] {
        let label = format!("offset {offset_s:+} s");
        let run = run(clock(offset_s), 8, false);
        assert_eq!(run.lines.len(), run.reports.len());
        // The first window is a normal one; it gives no fix, so the daemon searches.
        assert_eq!(run.reports[0].record.state, AcquisitionState::Tracking, "{label}");
        assert!(run.reports[0].record.fix.position_m.is_none(), "{label}");
        assert_eq!(run.reports[1].record.state, AcquisitionState::Searching, "{label}");
        assert_eq!(run.lines[1]["state"], "searching", "{label}");
        assert_eq!(run.lines[0]["clock"]["period_ambiguous"], false, "{label}");
        assert_eq!(run.lines[1]["clock"]["period_ambiguous"], true, "{label}");
        assert_tracking_again(&run, 1, first_audible_period(&run, 0), true, &label);
        assert_no_command_while_searching(&run, &label);
    }
}

#[test]
fn a_step_mid_run_is_lost_after_the_configured_cycles_then_found_again() {
    for right_at_start in [false, true] {
        let label = if right_at_start {
            "step of -7 s, the clock right at start"
        } else {
            "step of -7 s"
        };
        step_mid_run(right_at_start, label);
    }
}

fn step_mid_run(right_at_start: bool, label: &str) {
    let config = Config::default();
    let lost_after = config.acquisition.lost_after_cycles as usize;
    let clock = clock(0.0);
    let step_at_true_s = START + 41.0;
    clock.step_at_true_s(step_at_true_s, -7.0);
    let run = run(Arc::clone(&clock), 14, right_at_start);
    let first_after = run
        .truths
        .iter()
        .position(|t| t.window_true_s > step_at_true_s)
        .unwrap();
    for r in &run.reports[..first_after] {
        assert_eq!(r.record.state, AcquisitionState::Tracking, "{label}");
        assert!(r.record.fix.position_m.is_some(), "{label}: cycle {}", r.record.cycle);
        assert!(!r.record.clock.period_ambiguous);
    }
    // Deaf for `lost_after` normal windows, then a search.
    for r in &run.reports[first_after..first_after + lost_after] {
        assert_eq!(r.record.state, AcquisitionState::Tracking, "{label}");
        assert!(r.record.fix.position_m.is_none(), "{label}: {:?}", states(&run));
        assert!(r.record.fix.command.is_none());
    }
    let search = first_after + lost_after;
    assert_eq!(run.reports[search].record.state, AcquisitionState::Searching, "{label}");
    // The search sees +3 s modulo the period; the step measured since the last fix makes it
    // -7 s, known whole only when the clock was right at start.
    let audible = first_audible_period(&run, search);
    let tracked = assert_tracking_again(&run, search, audible, !right_at_start, label);
    let clock_record = &run.reports[tracked].record.clock;
    assert!((clock_record.stepped_s + 7.0).abs() < 1e-6, "{clock_record:?}");
    assert!((clock_record.correction_s + 7.0).abs() < 0.01, "{clock_record:?}");
    let true_error = run.truths[tracked].clock_error_s;
    assert!(
        (clock_record.offset_s - true_error).abs() < 1e-4,
        "{clock_record:?} vs {true_error}"
    );
    // The drift learned before the step carries over.
    assert!((clock_record.drift_ppm - DRIFT_PPM).abs() < 5.0, "{clock_record:?}");
    // Commands obeyed only from normal windows with a fix; none from the search.
    for r in &run.reports {
        if r.record.fix.command.is_some() {
            assert_eq!(r.record.state, AcquisitionState::Tracking);
            assert!(r.record.fix.position_m.is_some());
        }
    }
    assert!(run.reports[search].record.fix.command.is_none());
    assert!(run.truths[search].command.is_some() && run.truths[search].sequence_inside);
    // No fin goes on from the search window's opening to the first command after it.
    let searched_from = run.reports[search].window.opens_local_s;
    let first_again = run.reports[tracked].window.opens_local_s + config.capture.window_s;
    assert!(
        run.transitions
            .iter()
            .filter(|t| t.time_s > searched_from && t.time_s < first_again - 1e-6)
            .all(|t| !t.on),
        "{label}: a fin went on while searching"
    );
}

#[test]
fn fishloc_run_on_a_clock_off_by_one_and_a_half_seconds_finds_the_transmission() {
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("results.jsonl");
    let output = common::fishloc()
        .args([
            "run",
            "--sim",
            "--sim-clock-offset-s",
            "1.5",
            "--cycles",
            "4",
            "--results",
        ])
        .arg(&results)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let cycles: Vec<&str> = stdout.lines().filter(|l| l.starts_with('#')).collect();
    assert_eq!(cycles.len(), 4, "{stdout}");
    let shown: Vec<(bool, bool)> = cycles
        .iter()
        .map(|l| (l.contains(" searching "), l.contains(" at (")))
        .collect();
    // A normal window without a fix, the search's fix, then normal windows' fixes.
    assert_eq!(
        shown,
        [(false, false), (true, true), (false, true), (false, true)],
        "{stdout}"
    );
    let states: Vec<String> = std::fs::read_to_string(&results)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["state"].to_string())
        .collect();
    assert_eq!(
        states,
        ["\"tracking\"", "\"searching\"", "\"tracking\"", "\"tracking\""]
    );
}
