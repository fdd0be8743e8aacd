//! The daemon loop (`fishloc run`): it only orchestrates the edges, once per transmission.
//!
//! Input: [`DaemonParts`]: the config, a [`Clock`], an [`AudioSource`], a [`ResultSink`], the
//! [`FixOutput`]s, the [`SharedFins`] and a [`ServiceNotifier`]. Output, per cycle: one [`CycleRecord`] written to
//! the sink (the FIX record flattened, its `command` the one obeyed, plus `cycle`, `time_utc`, `clock`, `xruns`,
//! `fins`, `timing`, the filter's `track` and, after a short capture, `frames_captured`), published to each output and handed to the caller as a
//! [`CycleReport`]; fin levels on the output; to the service manager: ready at start, a watchdog
//! ping and a one-line status after every completed cycle, stopping at the end.
//!
//! One cycle: wait for the window ([`Schedule::wait_for_window`], moved by the tracking
//! filter's predicted offset) → capture → [`to_mono`] → [`Locator::locate`] → the heard
//! speakers' pseudoranges to the filter ([`DaemonTracker`]) → classify the command chirp from the fix's
//! transmission start ([`CommandBank::hear`]: none without a fix) → drive the fins →
//! write the record → feed the watchdog. Fins are ticked at every on/off edge while the loop
//! waits, and from a helper thread during a capture when the clock runs by itself (an
//! instant simulated clock only moves when the loop sleeps, and nothing runs during its
//! captures).
//!
//! Acquisition ([`Acquisition`]): while searching, the window is a search window (a period
//! plus a normal window, from the normal window's opening), located by a second [`Locator`]
//! planned for that length once; its fix restarts the filter with the clock offset modulo the
//! period and no command is heard from it. The record's `state` says which kind of window the
//! cycle captured.
//!
//! Clock offset and steps: see [`crate::robot::track`] (one model, the filter's). The record's
//! `clock.stepped_s` is the step seen since the first cycle (wall-clock minus monotonic time).
//!
//! Faults: a capture that fails gives a `no_signal` record with reason code `capture` (the
//! fins run out their command as usual) and the loop goes on; a capture that ran short is
//! located on the frames it holds, never on what the buffer held before, and says so in
//! `frames_captured`; a results log that cannot be written is logged and the loop goes on. A panic
//! inside a cycle is caught: the fins are shut down (latched off) and [`Daemon::run`] returns
//! [`DaemonError::Panicked`], so the process exits non-zero and systemd restarts it
//! (`Restart=on-failure`) from a known state, rather than running on with latched fins and
//! state a panic may have left half-updated; `StartLimitBurst` ends a crash loop.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use chrono::SecondsFormat;
use serde::Serialize;

use crate::config::Config;
use crate::core::arrivals::LocateHints;
use crate::core::burst::demodulator::BurstReceiver;
use crate::core::burst::frame::{BurstCommand, Frame};
use crate::core::capture::{to_mono, CaptureInfo};
use crate::core::command::{CommandBank, DetectedCommand};
use crate::core::depth::DepthFix;
use crate::core::pipeline::{Locator, NoSignalReason, Outcome, Verdict};
use crate::core::protocol::FinCommand;
use crate::core::report::{BurstReport, FixRecord};
use crate::core::solution::DepthMeasurement;
use crate::core::sound_speed::{SoundSpeed, SoundSpeedSource};
use crate::core::tracking::TrackingError;
use crate::robot::acquisition::{Acquisition, AcquisitionState, WindowOutcome};
use crate::robot::audio::{AudioError, AudioSource, CaptureWindow};
use crate::robot::clock::Clock;
use crate::robot::depth::DepthGauge;
use crate::robot::fins::{FinDriver, FinError, FinLevels, SharedFins, Watchdog};
use crate::robot::notify::ServiceNotifier;
use crate::robot::outputs::FixOutput;
use crate::robot::schedule::{Schedule, ScheduleError, Window};
use crate::robot::sink::ResultSink;
use crate::robot::track::{ClockRejection, CycleClock, DaemonTracker, TrackRecord};

/// The fins' watchdog runs on real time; `fins.watchdog_s` is clock time (a few cycles). A
/// replay or simulation paced slower than real time stretches it by the pace, so a slow replay
/// does not trip it; a faster or instant one keeps the real-time bound, never a shorter one (a
/// cycle's computing takes its real time whatever the pace).
fn watchdog_timeout(watchdog_s: f64, clock: &dyn Clock) -> Duration {
    Duration::from_secs_f64(watchdog_s * clock.real_s_per_clock_s().max(1.0))
}

/// While a capture runs, the helper thread re-reads the clock at least this often (clock s),
/// so it ends soon after the capture.
const CAPTURE_TICK_CHUNK_S: f64 = 0.1;

#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Schedule(#[from] ScheduleError),
    #[error(transparent)]
    Tracking(#[from] TrackingError),
    #[error(transparent)]
    Fins(#[from] FinError),
    #[error("cycle {cycle} panicked: {message}; fins are off")]
    Panicked { cycle: u64, message: String },
}

/// What the daemon runs on.
pub struct DaemonParts {
    pub config: Config,
    pub clock: Arc<dyn Clock>,
    pub source: Box<dyn AudioSource>,
    pub sink: Box<dyn ResultSink>,
    /// Published to after the sink, each cycle (gpsd, chrony); none by default.
    pub outputs: Vec<Box<dyn FixOutput>>,
    pub fins: Arc<SharedFins>,
    pub notifier: Arc<dyn ServiceNotifier>,
    /// Whether time passes on its own while a capture blocks (the system clock, a paced
    /// simulated clock): then a helper thread keeps the fins oscillating during captures.
    pub clock_runs_by_itself: bool,
}

/// The receiver clock as the cycle record reports it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClockRecord {
    /// Receiver minus transmitter clock (s): the filter's estimate after this cycle.
    pub offset_s: f64,
    pub drift_ppm: f64,
    /// The offset this cycle's window was moved by (s).
    pub correction_s: f64,
    /// Whether the correction changed by at least one sample since the previous cycle.
    pub window_moved: bool,
    /// This cycle's measured offset, from an accepted fix.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub measured_offset_s: Option<f64>,
    /// The measured offset's 1-sigma (s), from the fix's clock-bias variance: for the outputs
    /// (chrony), not logged (the FIX record's schema stays as it is).
    #[serde(skip)]
    pub measured_sigma_s: Option<f64>,
    /// How far the receiver clock has been stepped since the first cycle (s): the change in
    /// wall-clock minus monotonic time, read at the window's opening.
    pub stepped_s: f64,
    /// Why the filter did not learn the measured offset.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rejected: Option<ClockRejection>,
    /// Whether the offset came from a search, so it is known only modulo the period.
    pub period_ambiguous: bool,
}

/// One line of the results log.
#[derive(Debug, Clone, Serialize)]
pub struct CycleRecord {
    #[serde(flatten)]
    pub fix: FixRecord,
    pub cycle: u64,
    /// The kind of window this cycle captured.
    pub state: AcquisitionState,
    /// When the transmission was expected, on the receiver clock (UTC).
    pub time_utc: String,
    pub clock: ClockRecord,
    /// Capture overruns since the source started (the last count known, when a capture failed).
    pub xruns: u64,
    /// The fins right after this cycle's command (if any) was applied.
    pub fins: FinLevels,
    pub timing: CycleTiming,
    /// Frames the capture delivered, when fewer than the window's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames_captured: Option<usize>,
    /// The tracking filter's estimate after this cycle, when it has a track. Never published
    /// to the outputs: they take the verified single fix only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub track: Option<TrackRecord>,
    /// The command burst heard from this cycle's fix, for whomever it was.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub burst: Option<BurstRecord>,
}

/// A command burst as the results line logs it: as the FIX record would, and whether this
/// robot acted on it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BurstRecord {
    #[serde(flatten)]
    pub heard: BurstReport,
    /// Whether this robot acted on it: CRC good, addressed to it or all, a command it can do.
    pub obeyed: bool,
}

/// Where a cycle's time went (real milliseconds, monotonic clock).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleTiming {
    /// From the window's opening to the capture's return: the recording itself on a live
    /// device (about `capture.window_s`), the rendering on the simulated tank.
    pub capture_ms: f64,
    /// From the capture's return to the record: localization, clock tracking, command
    /// classification and the fins. It must stay well below `schedule.period_s`.
    pub processing_ms: f64,
}

/// A completed cycle, for the caller.
#[derive(Debug, Clone)]
pub struct CycleReport {
    pub record: CycleRecord,
    pub window: Window,
    /// Set when the record could not be written to the sink.
    pub sink_error: Option<String>,
}

/// Why [`Daemon::run`] ended without an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The stop flag was raised (SIGTERM / SIGINT).
    Requested,
    CyclesDone,
    /// The audio source has nothing more (the end of a replay list).
    SourceExhausted,
}

enum CycleEnd {
    Completed(Box<CycleReport>),
    Stopped,
    SourceExhausted,
}

pub struct Daemon {
    config: Config,
    clock: Arc<dyn Clock>,
    source: Box<dyn AudioSource>,
    sink: Box<dyn ResultSink>,
    outputs: Vec<Box<dyn FixOutput>>,
    shared_fins: Arc<SharedFins>,
    fins: Mutex<FinDriver>,
    notifier: Arc<dyn ServiceNotifier>,
    clock_runs_by_itself: bool,
    schedule: Schedule,
    tracker: DaemonTracker,
    acquisition: Acquisition,
    locator: Locator,
    /// Planned for search windows.
    search_locator: Locator,
    commands: CommandBank,
    /// When `commands.scheme` includes bursts.
    bursts: Option<BurstReceiver>,
    frames: Vec<f32>,
    mono: Vec<f32>,
    cycle: u64,
    previous_correction_s: f64,
    /// Wall-clock minus monotonic time at the first cycle (s).
    unstepped_gap_s: Option<f64>,
    /// The source's overrun count at its latest successful capture.
    xruns: u64,
    /// The depth sensor, if the robot has one.
    depth: Option<DepthGauge>,
}

impl Daemon {
    pub fn new(parts: DaemonParts) -> Result<Daemon, DaemonError> {
        let config = parts.config;
        let most_frames = config.search_window_samples();
        Ok(Daemon {
            schedule: Schedule::from_config(&config)?,
            tracker: DaemonTracker::new(config.tracking.settings(&config.setup()), config.schedule.period_s)?,
            acquisition: Acquisition::new(&config.acquisition),
            locator: Locator::new(&config.setup()),
            search_locator: Locator::new(&config.search_setup()),
            commands: CommandBank::new(&config.setup()),
            bursts: config
                .commands
                .scheme
                .bursts()
                .then(|| BurstReceiver::new(&config.setup())),
            fins: Mutex::new(FinDriver::new(&config.fins, Arc::clone(&parts.fins))),
            shared_fins: parts.fins,
            clock: parts.clock,
            source: parts.source,
            sink: parts.sink,
            outputs: parts.outputs,
            notifier: parts.notifier,
            clock_runs_by_itself: parts.clock_runs_by_itself,
            frames: Vec::with_capacity(most_frames * usize::from(config.audio.channels)),
            mono: Vec::with_capacity(most_frames),
            cycle: 0,
            previous_correction_s: 0.0,
            unstepped_gap_s: None,
            xruns: 0,
            depth: None,
            config,
        })
    }

    /// The clock was known right at start (NTP had set it): a search's offset is then known
    /// whole (see [`crate::robot::acquisition`]).
    pub fn with_clock_right_at_start(mut self) -> Daemon {
        self.acquisition = self.acquisition.with_clock_right_at_start();
        self
    }

    /// Reads `gauge` once per cycle, after the capture: its z goes to the locator (so three
    /// speakers give a `depth_aided` fix) and to the filter as a measurement.
    pub fn with_depth(mut self, gauge: DepthGauge) -> Daemon {
        self.depth = Some(gauge);
        self
    }

    /// Runs cycles until `stop()` says so, `max_cycles` are done or the source is exhausted,
    /// calling `on_cycle` after each; the fins end neutral.
    pub fn run(
        &mut self,
        stop: &dyn Fn() -> bool,
        max_cycles: Option<u64>,
        on_cycle: &mut dyn FnMut(&CycleReport),
    ) -> Result<StopReason, DaemonError> {
        let watchdog = Watchdog::start(
            Arc::clone(&self.shared_fins),
            watchdog_timeout(self.config.fins.watchdog_s, &*self.clock),
        )?;
        self.notifier.ready();
        log::info!(
            "running: capturing from {}, results to {}",
            self.source.describe(),
            self.sink.describe()
        );
        let result = loop {
            if max_cycles.is_some_and(|max| self.cycle >= max) {
                break Ok(StopReason::CyclesDone);
            }
            match catch_unwind(AssertUnwindSafe(|| self.run_cycle(stop))) {
                Ok(CycleEnd::Completed(report)) => {
                    watchdog.feed();
                    self.notifier.watchdog();
                    self.notifier.status(&status_line(&report.record));
                    on_cycle(&report);
                }
                Ok(CycleEnd::Stopped) => break Ok(StopReason::Requested),
                Ok(CycleEnd::SourceExhausted) => break Ok(StopReason::SourceExhausted),
                Err(panic) => {
                    let message = panic_message(&*panic);
                    if let Err(e) = self.shared_fins.shut_down() {
                        log::error!("could not turn the fins off after a panic: {e}");
                    }
                    log::error!(
                        "cycle {} panicked: {message}; fins off, exiting for a restart",
                        self.cycle
                    );
                    break Err(DaemonError::Panicked {
                        cycle: self.cycle,
                        message,
                    });
                }
            }
        };
        if let Err(e) = lock(&self.fins).neutral() {
            log::error!("could not turn the fins off: {e}");
        }
        self.notifier.stopping();
        result
    }

    fn run_cycle(&mut self, stop: &dyn Fn() -> bool) -> CycleEnd {
        let unstepped_now_s = self.clock.now_s() - self.stepped_s();
        let correction_s = self.tracker.predict_offset_s(unstepped_now_s);
        let waiting = FinTickingClock {
            clock: &*self.clock,
            fins: &self.fins,
        };
        let window = self.schedule.wait_for_window(&waiting, correction_s);
        if stop() {
            return CycleEnd::Stopped;
        }
        let stepped_s = self.stepped_s();
        let state = self.acquisition.state();
        let mut hints = LocateHints {
            expected_start_s: window.transmission_local_s - window.opens_local_s,
            sample_clock_ppm: self.tracker.drift_ppm(),
            // The microphone's I2S clocks come from the same crystal as the receiver clock
            // whose drift is tracked; the solver still fits the ratio within its prior.
            sample_clock_sigma_ppm: self.config.solver.sample_clock_sigma_ppm,
            depth: None,
            // A search window's track is lost: nothing of it may choose between two roots.
            previous_fix: match state {
                AcquisitionState::Tracking => self.tracker.previous_fix(window.opens_local_s - stepped_s),
                AcquisitionState::Searching => None,
            },
        };
        let frames = match state {
            AcquisitionState::Tracking => self.config.window_samples(),
            AcquisitionState::Searching => self.config.search_window_samples(),
        };
        let capture_started = Instant::now();
        let captured = self.capture(&window, frames);
        let processing_started = Instant::now();
        let depth = self.read_depth();
        hints.depth = depth.map(|fix| DepthMeasurement {
            z_m: fix.microphone_z_m,
            sigma_m: fix.microphone_z_sigma_m,
        });
        let configured_m_s = self.config.sound_speed_m_s;
        let sound_speed = depth.map_or(SoundSpeed::configured(configured_m_s), |fix| {
            SoundSpeed::from_depth(configured_m_s, &fix)
        });
        self.set_sound_speed(sound_speed);
        let locator = match state {
            AcquisitionState::Tracking => &mut self.locator,
            AcquisitionState::Searching => &mut self.search_locator,
        };
        let (outcome, clipped, frames_captured) = match captured {
            Ok(captured) => (
                locator.locate_capture(&self.mono, &captured.info, &hints),
                captured.info.clipped_samples,
                captured.short_of_window,
            ),
            Err(CaptureFailure::Exhausted) => return CycleEnd::SourceExhausted,
            Err(CaptureFailure::Failed(reason)) => {
                log::error!("cycle {}: capture failed: {reason}", self.cycle);
                (capture_failed(&self.config, reason, sound_speed), 0, None)
            }
        };
        // A search window's fix only sets the clock: a command acts from a normal window alone.
        let (chirp, burst) = match state {
            AcquisitionState::Tracking => (
                self.config
                    .commands
                    .scheme
                    .chirps()
                    .then(|| {
                        self.commands
                            .hear(&self.mono, &outcome, hints.sample_clock_ppm)
                            .detected()
                    })
                    .flatten(),
                self.bursts
                    .as_mut()
                    .and_then(|b| b.hear(&self.mono, &outcome, hints.sample_clock_ppm).heard()),
            ),
            AcquisitionState::Searching => (None, None),
        };
        let obeyed_burst = burst.and_then(|b| b.for_robot(self.config.commands.burst.robot_id));
        let fix = FixRecord::new(&outcome, None, clipped).with_command(chirp);
        let next = self.acquisition.after_window(window_outcome(&outcome));
        if next != state {
            log::info!("cycle {}: {} from the next window on", self.cycle, next.name());
        }
        let (clock, track) = self.track_clock(state, &outcome, &hints, &window, correction_s, stepped_s);
        let acted = obeyed_burst.is_some_and(|frame| self.can_obey(&frame));
        // A burst for this robot wins over a single chirp of the same cycle (a transmitter with
        // scheme "both" sends an old schedule line as both: the same command).
        let fins = self.drive_fins(chirp.filter(|_| !acted), obeyed_burst.filter(|_| acted));
        if let Some(b) = &burst {
            log::info!(
                "cycle {}: burst for {} ({:.1} dB{}): {}",
                self.cycle,
                b.address,
                b.snr_db,
                b.corrected_symbol
                    .map_or(String::new(), |n| format!(", symbol {n} corrected")),
                match (b.frame, acted) {
                    (Ok(f), true) => format!("{} {} s, obeyed", f.command, f.parameter),
                    (Ok(f), false) if obeyed_burst.is_some() => format!("{}: no actuator for it", f.command),
                    (Ok(_), false) => "for another robot".to_string(),
                    (Err(e), _) => e.to_string(),
                }
            );
        }
        let record = CycleRecord {
            fix,
            cycle: self.cycle,
            state,
            time_utc: window
                .transmission_utc()
                .map(|t| t.to_rfc3339_opts(SecondsFormat::Millis, true))
                .unwrap_or_default(),
            clock,
            xruns: self.xruns,
            fins,
            timing: CycleTiming {
                capture_ms: milliseconds(processing_started - capture_started),
                processing_ms: milliseconds(processing_started.elapsed()),
            },
            frames_captured,
            track,
            burst: burst.map(|b| BurstRecord {
                heard: BurstReport::of(&b),
                obeyed: acted,
            }),
        };
        let sink_error = match serde_json::to_string(&record) {
            Ok(line) => self.sink.write_line(&line).err().map(|e| e.to_string()),
            Err(e) => Some(format!("cannot serialise the record: {e}")),
        };
        if let Some(e) = &sink_error {
            log::error!("cycle {}: {e}", self.cycle);
        }
        for output in &mut self.outputs {
            if let Err(e) = output.publish(&record, &window) {
                log::warn!("cycle {}: {e}", self.cycle);
            }
        }
        self.cycle += 1;
        CycleEnd::Completed(Box::new(CycleReport {
            record,
            window,
            sink_error,
        }))
    }

    /// Captures `frames` from `window`'s opening into `self.mono` and notes the source's
    /// overrun count.
    fn capture(&mut self, window: &Window, frames: usize) -> Result<Captured, CaptureFailure> {
        let capture = CaptureWindow {
            start_local_s: window.opens_local_s,
            frames,
            sample_rate: self.config.sample_rate_hz,
        };
        let report = if self.clock_runs_by_itself {
            let done = AtomicBool::new(false);
            let (clock, fins, source, frames) = (&*self.clock, &self.fins, &mut self.source, &mut self.frames);
            std::thread::scope(|scope| {
                let ticker = std::thread::Builder::new()
                    .name("fishloc-fins".into())
                    .spawn_scoped(scope, || tick_fins_until(clock, fins, &done));
                if let Err(e) = &ticker {
                    log::warn!("no fin ticks during this capture: cannot start the thread: {e}");
                }
                let report = source.capture(&capture, frames);
                done.store(true, Ordering::SeqCst);
                report
            })
        } else {
            self.source.capture(&capture, &mut self.frames)
        };
        let report = report.map_err(|e| match e {
            AudioError::Exhausted => CaptureFailure::Exhausted,
            other => CaptureFailure::Failed(other.to_string()),
        })?;
        self.xruns = report.overruns;
        // Only what the source says it wrote: never samples left over from an earlier window.
        let samples = report.frames.saturating_mul(report.channels);
        let Some(frames) = self.frames.get(..samples) else {
            return Err(CaptureFailure::Failed(format!(
                "the source reported {} frames of {} channel(s) but delivered {} samples",
                report.frames,
                report.channels,
                self.frames.len()
            )));
        };
        let info = to_mono(frames, report.channels, self.config.capture.channel, &mut self.mono)
            .map_err(|e| CaptureFailure::Failed(e.to_string()))?;
        let short_of_window = (report.frames < capture.frames).then_some(report.frames);
        if let Some(got) = short_of_window {
            log::warn!(
                "cycle {}: the capture ran short: {got} of {} frames",
                self.cycle,
                capture.frames
            );
        }
        Ok(Captured { info, short_of_window })
    }

    /// Feeds the cycle to the filter; the clock and the track as the record reports them.
    fn track_clock(
        &mut self,
        state: AcquisitionState,
        outcome: &Outcome,
        hints: &LocateHints,
        window: &Window,
        correction_s: f64,
        stepped_s: f64,
    ) -> (ClockRecord, Option<TrackRecord>) {
        let (clock, report) = self.tracker.cycle(&CycleClock {
            state,
            outcome,
            expected_start_s: hints.expected_start_s,
            sample_clock_ppm: hints.sample_clock_ppm,
            correction_s,
            stepped_s,
            opens_local_s: window.opens_local_s,
            depth: hints.depth,
        });
        let one_sample_s = 1.0 / self.config.fs();
        let window_moved = (correction_s - self.previous_correction_s).abs() >= one_sample_s;
        self.previous_correction_s = correction_s;
        let record = ClockRecord {
            offset_s: clock.offset_s,
            drift_ppm: clock.drift_ppm,
            correction_s,
            window_moved,
            measured_offset_s: clock.measured_offset_s,
            measured_sigma_s: clock.measured_sigma_s,
            stepped_s,
            rejected: clock.rejected,
            period_ambiguous: self.acquisition.period_ambiguous(),
        };
        let track = report.and_then(|r| TrackRecord::of(&r, self.tracker.sound_speed_m_s()));
        (record, track)
    }

    /// Locates and tracks at `speed` from this cycle on (both locators and the filter, whose
    /// clock states are rescaled); a change of where it comes from is logged.
    fn set_sound_speed(&mut self, speed: SoundSpeed) {
        let previous = self.locator.sound_speed();
        if speed == previous {
            return;
        }
        if speed.source != previous.source {
            match speed.source {
                SoundSpeedSource::TemperatureRejected => log::warn!(
                    "cycle {}: the depth sensor reads {:?} °C, outside the sound speed equation's 0-40 °C: \
                     locating at the configured {} m/s",
                    self.cycle,
                    speed.temperature_c,
                    speed.m_s
                ),
                _ => log::info!(
                    "cycle {}: sound speed {:.2} m/s ({:?})",
                    self.cycle,
                    speed.m_s,
                    speed.source
                ),
            }
        }
        let set = self
            .locator
            .set_sound_speed(speed)
            .and_then(|()| self.search_locator.set_sound_speed(speed));
        if let Err(e) = set {
            log::error!("cycle {}: {e}; the speed stays as it was", self.cycle);
            return;
        }
        if let Err(e) = self.tracker.set_sound_speed_m_s(speed.m_s) {
            log::error!("cycle {}: {e}", self.cycle);
        }
    }

    /// The depth sensor's reading (z, temperature, sound speed), if there is one and it reads;
    /// a failed reading is logged and the cycle goes on without it.
    fn read_depth(&mut self) -> Option<DepthFix> {
        match self.depth.as_mut()?.read() {
            Ok(fix) => Some(fix),
            Err(e) => {
                log::warn!("cycle {}: no depth: {e}", self.cycle);
                None
            }
        }
    }

    /// How far the receiver clock has been stepped since the first call (s).
    fn stepped_s(&mut self) -> f64 {
        let gap_s = self.clock.now_s() - self.clock.monotonic_s();
        gap_s - *self.unstepped_gap_s.get_or_insert(gap_s)
    }

    /// Whether the fins can carry out a burst's command (they have no depth actuator).
    fn can_obey(&self, frame: &Frame) -> bool {
        !matches!(
            frame.command,
            BurstCommand::Dive | BurstCommand::Surface | BurstCommand::Hold
        )
    }

    /// Gives the fins this cycle's single-chirp command or burst (at most one), if any;
    /// returns their levels now.
    fn drive_fins(&mut self, command: Option<DetectedCommand>, burst: Option<Frame>) -> FinLevels {
        let now = self.clock.now_s();
        let mut driver = lock(&self.fins);
        if let Some(c) = command {
            log::info!(
                "cycle {}: command {:?} ({:.1} dB, margin {:.1} dB)",
                self.cycle,
                c.command,
                c.snr_db,
                c.margin_db
            );
            driver.command(c.command, now);
        }
        if let Some(frame) = burst {
            let run_s = (frame.parameter > 0).then_some(f64::from(frame.parameter));
            match frame.command {
                BurstCommand::Forward => driver.command_lasting(FinCommand::Forward, now, run_s),
                BurstCommand::Left => driver.command_lasting(FinCommand::Left, now, run_s),
                BurstCommand::Right => driver.command_lasting(FinCommand::Right, now, run_s),
                BurstCommand::Stop => driver.cancel(),
                BurstCommand::Dive | BurstCommand::Surface | BurstCommand::Hold => {}
            }
        }
        tick(&mut driver, now)
    }
}

struct Captured {
    info: CaptureInfo,
    /// The frames delivered, when fewer than the window's.
    short_of_window: Option<usize>,
}

enum CaptureFailure {
    Exhausted,
    Failed(String),
}

fn milliseconds(d: Duration) -> f64 {
    (d.as_secs_f64() * 1e4).round() / 10.0
}

/// The outcome of a cycle whose capture failed.
fn capture_failed(config: &Config, reason: String, sound_speed: SoundSpeed) -> Outcome {
    let mut outcome = Outcome::no_signal(&config.setup(), NoSignalReason::Capture(reason));
    outcome.sound_speed = sound_speed;
    outcome
}

/// What a cycle's window gave, for the acquisition.
fn window_outcome(outcome: &Outcome) -> WindowOutcome {
    match &outcome.verdict {
        Verdict::Fix(_) => WindowOutcome::Fix,
        Verdict::NoSignal(NoSignalReason::Capture(_)) => WindowOutcome::NotCaptured,
        _ => WindowOutcome::NoFix,
    }
}

/// The loop's clock for waiting: sleeps from fin edge to fin edge, ticking the fins at each.
struct FinTickingClock<'a> {
    clock: &'a dyn Clock,
    fins: &'a Mutex<FinDriver>,
}

impl Clock for FinTickingClock<'_> {
    fn now_s(&self) -> f64 {
        self.clock.now_s()
    }

    fn monotonic_s(&self) -> f64 {
        self.clock.monotonic_s()
    }

    fn sleep_until_s(&self, t: f64) {
        loop {
            let now = self.clock.now_s();
            let next_edge = {
                let mut driver = lock(self.fins);
                tick(&mut driver, now);
                driver.machine().next_change_s(now)
            };
            if now.partial_cmp(&t) != Some(std::cmp::Ordering::Less) {
                return;
            }
            match next_edge {
                Some(edge) if edge < t => {
                    self.clock.sleep_until_s(edge);
                    if self.clock.now_s() < edge {
                        // Woken early: the clock was stepped back; the caller re-plans.
                        tick(&mut lock(self.fins), self.clock.now_s());
                        return;
                    }
                }
                _ => {
                    self.clock.sleep_until_s(t);
                    tick(&mut lock(self.fins), self.clock.now_s());
                    return;
                }
            }
        }
    }
}

/// Ticks the fins at their edges until `done` or they are neutral (only the loop commands
/// them, and it is busy capturing).
fn tick_fins_until(clock: &dyn Clock, fins: &Mutex<FinDriver>, done: &AtomicBool) {
    while !done.load(Ordering::SeqCst) {
        let now = clock.now_s();
        let next_edge = {
            let mut driver = lock(fins);
            tick(&mut driver, now);
            driver.machine().next_change_s(now)
        };
        let Some(edge) = next_edge else { return };
        clock.sleep_until_s(edge.min(now + CAPTURE_TICK_CHUNK_S));
    }
}

/// Writes the fin levels at `now`; a failed write is logged and reported as all off.
fn tick(driver: &mut FinDriver, now: f64) -> FinLevels {
    driver.tick(now).unwrap_or_else(|e| {
        log::error!("fins: {e}");
        FinLevels::OFF
    })
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// What a cycle gave, in one line for the service manager (`systemctl status`).
fn status_line(record: &CycleRecord) -> String {
    let fix = &record.fix;
    let state = record.state.name();
    match fix.position_m {
        Some([x, y, z]) => format!("{state}: cycle {}: fix at ({x:.3}, {y:.3}, {z:.3}) m", record.cycle),
        None => format!(
            "{state}: cycle {}: no fix ({}): {}",
            record.cycle,
            fix.reason_code.as_deref().unwrap_or_default(),
            fix.reason.as_deref().unwrap_or_default()
        ),
    }
}

fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(no message)".into())
}

#[cfg(test)]
pub(crate) mod tests {
    use std::collections::BTreeSet;

    use super::*;
    use crate::core::burst::frame::Address;
    use crate::core::report::tests::{doc_column, field_names, full_record};
    use crate::core::tracking::{Verdict, Withheld};
    use crate::robot::clock::{SimClock, SystemClock};
    use crate::robot::track::{ObservationKind, RejectedObservation};

    /// A replay at a quarter of real time gets four times the watchdog's clock time in real time;
    /// real time, a faster pace and an instant clock keep it as configured.
    #[test]
    fn the_watchdog_stretches_with_a_pace_slower_than_real_time() {
        let sim = |speed| SimClock::new(1.8e9, speed).unwrap();
        let timeout = |clock: &dyn Clock| watchdog_timeout(30.0, clock).as_secs_f64();
        assert_eq!(timeout(&sim(0.25)), 120.0);
        assert_eq!(timeout(&sim(0.5)), 60.0);
        for same in [
            timeout(&SystemClock),
            timeout(&sim(1.0)),
            timeout(&sim(20.0)),
            timeout(&sim(0.0)),
        ] {
            assert_eq!(same, 30.0);
        }
    }

    /// A cycle record with every optional field present, the clock's rejection `rejected`.
    pub(crate) fn full_cycle_record(rejected: ClockRejection) -> CycleRecord {
        CycleRecord {
            fix: FixRecord {
                file: None,
                ..full_record()
            },
            cycle: 3,
            state: AcquisitionState::Tracking,
            time_utc: String::new(),
            clock: ClockRecord {
                offset_s: 0.0,
                drift_ppm: 0.0,
                correction_s: 0.0,
                window_moved: false,
                measured_offset_s: Some(0.0),
                measured_sigma_s: Some(1e-5),
                stepped_s: 0.0,
                rejected: Some(rejected),
                period_ambiguous: false,
            },
            xruns: 0,
            fins: FinLevels::OFF,
            timing: CycleTiming {
                capture_ms: 0.0,
                processing_ms: 0.0,
            },
            frames_captured: Some(1),
            track: Some(TrackRecord {
                verdict: Verdict::Withheld,
                withheld: Some(Withheld::Unconverged),
                reinitialised: false,
                position_m: [0.0; 3],
                sigma_m: [0.01; 3],
                horizontal_95_m: 0.03,
                vertical_95_m: 0.02,
                clock_offset_s: 0.0,
                clock_offset_sigma_s: 1e-5,
                drift_ppm: 0.0,
                drift_sigma_ppm: 0.1,
                rejected: vec![
                    RejectedObservation {
                        source: ObservationKind::Speaker,
                        speaker: Some(2),
                        innovation_m: 0.3,
                        normalised: 6.0,
                    },
                    RejectedObservation {
                        source: ObservationKind::Depth,
                        speaker: None,
                        innovation_m: 0.1,
                        normalised: 5.0,
                    },
                ],
            }),
            burst: Some(BurstRecord {
                heard: BurstReport {
                    address: Address::Robot(3),
                    crc_ok: true,
                    snr_db: 25.0,
                    command: Some(BurstCommand::Left),
                    parameter: Some(4),
                    period: Some(1),
                    corrected_symbol: Some(9),
                },
                obeyed: true,
            }),
        }
    }

    #[test]
    fn the_doc_lists_exactly_the_results_line_fields_and_clock_rejections() {
        // The match stops compiling when a rejection is added, until it is listed here.
        let lines = [
            ClockRejection::InvalidSample,
            ClockRejection::Jump {
                residual_s: 1.0,
                limit_s: 0.1,
            },
            ClockRejection::Gate,
        ]
        .map(|r| match r {
            ClockRejection::InvalidSample | ClockRejection::Jump { .. } | ClockRejection::Gate => {
                serde_json::to_value(full_cycle_record(r)).unwrap()
            }
        });
        let fix_fields = field_names(&serde_json::to_value(full_record()).unwrap());
        let line_fields: BTreeSet<String> = lines.iter().flat_map(field_names).collect();
        assert!(!line_fields.contains("file"), "the results line has no `file`");
        let added: BTreeSet<String> = line_fields.difference(&fix_fields).cloned().collect();
        let documented: BTreeSet<String> = doc_column("## The results line", 0).into_iter().collect();
        assert_eq!(documented, added);
        let reasons: BTreeSet<String> = lines
            .iter()
            .map(|line| line["clock"]["rejected"]["reason"].as_str().unwrap().to_string())
            .collect();
        let documented: BTreeSet<String> = doc_column("### Clock rejections", 0).into_iter().collect();
        assert_eq!(documented, reasons);
    }

    #[test]
    fn the_status_line_says_where_the_fish_is_or_why_not() {
        let mut record = full_cycle_record(ClockRejection::InvalidSample);
        record.fix.position_m = Some([0.77, -0.77, 1.87]);
        assert_eq!(
            status_line(&record),
            "tracking: cycle 3: fix at (0.770, -0.770, 1.870) m"
        );
        record.fix.position_m = None;
        record.state = AcquisitionState::Searching;
        assert_eq!(status_line(&record), "searching: cycle 3: no fix (gdop): why");
    }
}
