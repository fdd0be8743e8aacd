//! `fishloc run`: assembles the daemon's parts (clock, audio source, fins, results log, the
//! fail-safes) from the config and the flags, runs it, and prints each cycle for a user.
//!
//! A replay (`audio.backend = "wav"`) runs the same daemon on a replay clock: a [`SimClock`]
//! without drift on which time moves only when the daemon waits (or at `--speed`), so a day of
//! recordings replays in the time it takes to locate them. Recordings that carry their start
//! times (a `<file>.json` sidecar or a UTC time in the name) are replayed at those times, the
//! clock starting at the first, gaps heard as silence; others take consecutive periods from now.
//! The fins are those `fins.output` / `--fins` name.

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use fishloc::config::{distance, AudioBackend, Config, DepthBackend, FinOutputKind};
use fishloc::robot::activation::take_datagram_socket;
use fishloc::robot::audio::wav_source::{ReplayTimeline, WavReplaySource};
use fishloc::robot::audio::AudioSource;
use fishloc::robot::clock::{Clock, SimClock, SystemClock};
use fishloc::robot::daemon::{CycleReport, Daemon, DaemonParts, StopReason};
use fishloc::robot::depth::DepthGauge;
use fishloc::robot::fins::{install_panic_failsafe, SharedFins, SignalFailsafe, SimFins};
use fishloc::robot::notify::ServiceNotifier;
use fishloc::robot::outputs::chrony::ChronySock;
use fishloc::robot::outputs::nmea::NmeaOutput;
use fishloc::robot::outputs::FixOutput;
use fishloc::robot::sink::JsonlFile;
use fishloc::robot::time_sync::ClockSync;
use fishloc::sim::depth::SimDepthSensor;
use fishloc::sim::source::{CommandPlan, PeriodCommands, SimSettings, SimSource, TruthLog};
use fishloc::tools::transmit::{played, CommandSchedule};

/// A replay of recordings with start times begins this long before the first, so the window
/// opening as it began is the first one waited for.
const REPLAY_LEAD_S: f64 = 0.001;
/// fishloc-nmea.socket's `FileDescriptorName=`.
const NMEA_SOCKET_NAME: &str = "nmea";
/// Cycles a simulated run does unless told otherwise.
const DEFAULT_SIM_CYCLES: u64 = 30;
/// After SIGTERM / SIGINT (fins already off) the loop gets this long to finish a cycle in
/// progress before the process exits anyway: a wait for the next window is not worth finishing,
/// and systemd's TimeoutStopSec is 10 s.
const STOP_GRACE: Duration = Duration::from_secs(3);

/// Clock, audio source, fins, whether the clock runs by itself, and the simulator's truths.
type Edges = (
    Arc<dyn Clock>,
    Box<dyn AudioSource>,
    Arc<SharedFins>,
    bool,
    Option<TruthLog>,
);

pub struct RunOptions {
    pub sim: bool,
    /// `--fins`: overrides `fins.output` (the simulated tank's default: simulated).
    pub fins: Option<FinOutputKind>,
    pub speed: f64,
    pub cycles: Option<u64>,
    pub results: Option<PathBuf>,
    pub sim_drift_ppm: f64,
    pub sim_clock_offset_s: f64,
    /// `--chrony-from-sim`: [chrony] also on a simulated or replay clock.
    pub chrony_from_sim: bool,
    /// `--sim-schedule`: the transmitter's command schedule the simulated tank plays.
    pub sim_schedule: Option<PathBuf>,
}

pub fn run(config: Config, options: &RunOptions) -> anyhow::Result<()> {
    // First, before any thread: taking the passed sockets edits the environment.
    let nmea_socket = take_datagram_socket(NMEA_SOCKET_NAME).context("the sockets systemd passed")?;
    let backend = if options.sim {
        AudioBackend::Sim
    } else {
        config.audio.backend
    };
    // A simulated run or a replay is not the robot's: unless told otherwise it logs to the temp
    // folder, never into the robot's results log.
    let results = options.results.clone().unwrap_or_else(|| match backend {
        AudioBackend::Sim => std::env::temp_dir().join("fishloc-sim-results.jsonl"),
        AudioBackend::Wav => std::env::temp_dir().join("fishloc-replay-results.jsonl"),
        AudioBackend::Alsa => PathBuf::from(&config.output.results_log),
    });
    let fin_output = options.fins.unwrap_or(match backend {
        AudioBackend::Sim => FinOutputKind::Simulated,
        _ => config.fins.output,
    });
    if options.sim_schedule.is_some() && backend != AudioBackend::Sim {
        anyhow::bail!(
            "--sim-schedule is what the simulated tank plays: only with `run --sim` (or audio.backend = \"sim\")"
        );
    }
    let sim_settings = sim_settings(&config, options.sim_schedule.as_deref())?;
    let sink = JsonlFile::open(&results)?;

    let mut clock_right_at_start = false;
    let (clock, source, fins, clock_runs_by_itself, truths): Edges = match backend {
        AudioBackend::Sim => {
            let clock = Arc::new(
                SimClock::new(SystemClock.now_s(), options.speed)?
                    .with_drift_ppm(options.sim_drift_ppm)
                    .with_offset_s(options.sim_clock_offset_s),
            );
            let source = SimSource::new(&config, Arc::clone(&clock), sim_settings)
                .context("cannot set up the simulated tank")?;
            let truths = source.truths();
            let fins = fins(&config, fin_output, clock.clone())?;
            (clock, Box::new(source), fins, options.speed > 0.0, Some(truths))
        }
        AudioBackend::Wav => {
            let timeline = ReplayTimeline {
                period_s: config.schedule.period_s,
                opens_s: config.schedule.offset_s - config.capture.pre_roll_s,
            };
            let source = WavReplaySource::from_config(&config.audio)?
                .with_start_times(config.schedule.period_s)?
                .with_timeline(timeline);
            // Recordings with times replay on their own: the clock starts just before the first.
            let start_s = source
                .first_start_s()
                .map_or_else(|| SystemClock.now_s(), |t| t - REPLAY_LEAD_S);
            let clock = Arc::new(SimClock::new(start_s, options.speed)?);
            let source = source.with_clock(clock.clone());
            let fins = fins(&config, fin_output, clock.clone())?;
            (clock, Box::new(source), fins, options.speed > 0.0, None)
        }
        AudioBackend::Alsa => {
            clock_right_at_start = log_clock_sync_at_start();
            let clock: Arc<dyn Clock> = Arc::new(SystemClock);
            let source = alsa_source(&config, Arc::clone(&clock))?;
            let fins = fins(&config, fin_output, Arc::clone(&clock))?;
            (clock, source, fins, true, None)
        }
    };
    install_panic_failsafe(Arc::clone(&fins));
    let signals = SignalFailsafe::install(Arc::clone(&fins))?;
    let notifier = service_notifier();
    exit_after_stop_grace(Arc::clone(&fins), Arc::clone(&notifier))?;

    let cycles = options
        .cycles
        .or((backend == AudioBackend::Sim).then_some(DEFAULT_SIM_CYCLES));
    let outputs = outputs(&config, backend, options.chrony_from_sim, nmea_socket)?;
    let period_now = ((clock.now_s() - config.schedule.offset_s) / config.schedule.period_s).floor() as i64;
    let depth = depth_gauge(&config, backend)?;
    let mut daemon = Daemon::new(DaemonParts {
        config,
        clock,
        source,
        sink: Box::new(sink),
        outputs,
        fins,
        notifier,
        clock_runs_by_itself,
    })
    .context("cannot start the daemon")?;
    if clock_right_at_start {
        daemon = daemon.with_clock_right_at_start();
    }
    if let Some(gauge) = depth {
        daemon = daemon.with_depth(gauge);
    }
    if truths.is_some() {
        println!(
            "simulated tank: receiver clock {:+.1} ms, {:+.1} ppm; now in period {}; results to {}",
            options.sim_clock_offset_s * 1e3,
            options.sim_drift_ppm,
            period_now,
            results.display()
        );
    }
    let mut print = |report: &CycleReport| println!("{}", describe(report, truths.as_ref()));
    if daemon.run(&|| signals.stop_requested(), cycles, &mut print)? == StopReason::Requested {
        log::info!("stopped on request");
    }
    Ok(())
}

/// The simulated tank's robot and what its transmitter plays: with `schedule`, that command
/// schedule file's chirps and bursts, as `fishloc transmit` would play them under
/// `commands.scheme`; without, a single chirp every third period.
fn sim_settings(config: &Config, schedule: Option<&Path>) -> anyhow::Result<SimSettings> {
    let Some(path) = schedule else {
        return Ok(SimSettings::default());
    };
    let schedule = CommandSchedule::load(path, config)?;
    let by_period = schedule
        .commands()
        .map(|(k, scheduled)| {
            let (chirp, burst) = played(config, scheduled, k);
            let chirp = chirp.map(|c| c.fin_command());
            (k, PeriodCommands { chirp, burst })
        })
        .collect();
    Ok(SimSettings {
        commands: CommandPlan::Schedule(by_period),
        ..SimSettings::default()
    })
}

/// The depth sensor `[depth]` names: the MS5837 on the robot, or the simulated one (only on the
/// simulated tank, where it reads the simulated robot's depth: at the surface while the gauge
/// takes the surface pressure, then on its level circle).
fn depth_gauge(config: &Config, backend: AudioBackend) -> anyhow::Result<Option<DepthGauge>> {
    let Some(depth) = config.depth.as_ref().filter(|d| d.backend == DepthBackend::Sim) else {
        return DepthGauge::open(config).context("cannot start the depth sensor");
    };
    if backend != AudioBackend::Sim {
        anyhow::bail!("depth.backend = \"sim\" reads the simulated tank's depth: only with `run --sim`");
    }
    let surface_z_m = depth.water_surface_z_m.unwrap_or_else(|| config.tank.depth_m());
    let dive_z_m = SimSettings::default().path.centre_m[2];
    let dives_at_s = f64::from(depth.surface_readings) / depth.sample_rate_hz;
    let trajectory = Box::new(move |t: f64| if t < dives_at_s { surface_z_m } else { dive_z_m });
    let sensor = SimDepthSensor::new(depth, &config.tank, trajectory)?;
    Ok(Some(DepthGauge::start(Box::new(sensor), depth, &config.tank)?))
}

/// What other software reads besides the results log: `[nmea]` when enabled, `[chrony]` from the
/// live clock (or a simulated one with `--chrony-from-sim`).
/// `[nmea]` sends on `nmea_socket` when systemd passed one (fishloc-nmea.socket), else on its own.
fn outputs(
    config: &Config,
    backend: AudioBackend,
    chrony_from_sim: bool,
    nmea_socket: Option<UdpSocket>,
) -> anyhow::Result<Vec<Box<dyn FixOutput>>> {
    let mut outputs: Vec<Box<dyn FixOutput>> = Vec::new();
    match (config.nmea.as_ref().filter(|n| n.enabled), nmea_socket) {
        (Some(nmea), Some(socket)) => {
            let output =
                NmeaOutput::on_passed_socket(socket, nmea.socket_address(), nmea.talker_id(), nmea.origin())
                    .with_context(|| format!("cannot send [nmea] to {} on the socket systemd passed", nmea.address))?;
            log::info!("publishing {}", output.describe());
            outputs.push(Box::new(output));
        }
        (Some(nmea), None) => {
            let output =
                NmeaOutput::new(nmea.socket_address(), nmea.talker_id(), nmea.origin()).with_context(|| {
                    format!(
                        "cannot open a UDP socket for [nmea] to {} (under systemd, whose unit allows no network, \
                     the socket comes from fishloc-nmea.socket: docs/DEPLOY.md section 8a)",
                        nmea.address
                    )
                })?;
            log::info!("publishing {}", output.describe());
            outputs.push(Box::new(output));
        }
        (None, Some(_)) => log::warn!("systemd passed a socket for [nmea], which the config does not enable"),
        (None, None) => {}
    }
    if let Some(chrony) = &config.chrony {
        // Only the live clock is the system clock chrony disciplines: a simulated or replayed
        // clock's offsets would be a wrong time fed to it.
        if backend == AudioBackend::Alsa || chrony_from_sim {
            let output = ChronySock::new(chrony).context("cannot open a socket to send chrony samples")?;
            if backend == AudioBackend::Alsa {
                log::info!("time samples to {}", output.describe());
            } else {
                log::warn!(
                    "the simulated clock's time samples to {} (--chrony-from-sim)",
                    output.describe()
                );
            }
            outputs.push(Box::new(output));
        } else {
            log::warn!("[chrony] ignored: a simulated run's or a replay's clock is not the system clock");
        }
    }
    Ok(outputs)
}

/// The live capture window is placed by the system clock: say at start whether NTP had set it,
/// and return whether it had (a search then knows the offset's whole periods).
fn log_clock_sync_at_start() -> bool {
    match fishloc::robot::time_sync::clock_sync() {
        sync @ ClockSync::Synchronised(_) => {
            log::info!("system clock at start: {sync}");
            true
        }
        sync => {
            log::warn!(
                "system clock at start: {sync}; the capture window is placed by this clock: if it is off by more \
             than the window's slack, the first window hears nothing and the daemon searches a whole period"
            );
            false
        }
    }
}

/// The microphone: opened now if it is there, else retried with back-off while the daemon runs
/// (the stream's later losses are repaired inside [`AlsaSource`]).
#[cfg(feature = "alsa")]
fn alsa_source(config: &Config, clock: Arc<dyn Clock>) -> anyhow::Result<Box<dyn AudioSource>> {
    use fishloc::robot::audio::alsa::{AlsaSettings, AlsaSource};
    use fishloc::robot::audio::deferred::DeferredSource;
    let settings = AlsaSettings::from_config(config);
    let name = format!("ALSA capture device `{}`", settings.device);
    let backoff_max = settings.reopen_backoff_max;
    let open =
        Box::new(move || AlsaSource::open(settings.clone()).map(|source| Box::new(source) as Box<dyn AudioSource>));
    Ok(Box::new(DeferredSource::open(name, clock, backoff_max, open)))
}

#[cfg(not(feature = "alsa"))]
fn alsa_source(_config: &Config, _clock: Arc<dyn Clock>) -> anyhow::Result<Box<dyn AudioSource>> {
    anyhow::bail!(
        "audio.backend = \"alsa\" needs live capture, which this build lacks: build with \
         `cargo build --release --features alsa` (needs libasound2-dev), or use `run --sim`"
    )
}

/// The fins `kind` names, on `clock`'s time.
fn fins(config: &Config, kind: FinOutputKind, clock: Arc<dyn Clock>) -> anyhow::Result<Arc<SharedFins>> {
    match kind {
        FinOutputKind::Gpio => gpio_fins(config).context(
            "the fins are on the GPIO (fins.output = \"gpio\"); off the robot, use --fins simulated or logged",
        ),
        FinOutputKind::Simulated => Ok(SharedFins::new(SimFins::new(clock))),
        FinOutputKind::Logged => Ok(SharedFins::new(SimFins::logged(clock))),
    }
}

/// The robot's fins on the GPIO, driven off from the start.
#[cfg(feature = "gpio")]
fn gpio_fins(config: &Config) -> anyhow::Result<Arc<SharedFins>> {
    let fins = fishloc::robot::fins::GpioFins::open(&config.fins)?;
    Ok(SharedFins::new(fins))
}

#[cfg(not(feature = "gpio"))]
fn gpio_fins(_config: &Config) -> anyhow::Result<Arc<SharedFins>> {
    Err(anyhow::anyhow!(
        "this fishloc was built without the `gpio` feature: a run with real fins drives them on the GPIO; \
         build with `--features gpio` (the robot's `--features robot` has it), or use `run --sim` \
         or `--fins simulated`"
    ))
}

/// systemd's notify socket, in a build with the `systemd` feature.
#[cfg(feature = "systemd")]
fn service_notifier() -> Arc<dyn ServiceNotifier> {
    Arc::new(fishloc::robot::notify::SystemdNotifier)
}

#[cfg(not(feature = "systemd"))]
fn service_notifier() -> Arc<dyn ServiceNotifier> {
    Arc::new(fishloc::robot::notify::NullNotifier)
}

/// On SIGTERM / SIGINT, turns the fins off and exits once [`STOP_GRACE`] has passed, in case
/// the loop is still asleep waiting for a window (it exits by itself between phases).
fn exit_after_stop_grace(fins: Arc<SharedFins>, notifier: Arc<dyn ServiceNotifier>) -> anyhow::Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let mut signals =
        signal_hook::iterator::Signals::new([SIGTERM, SIGINT]).context("cannot listen for SIGTERM / SIGINT")?;
    std::thread::Builder::new()
        .name("fishloc-stop".into())
        .spawn(move || {
            if signals.forever().next().is_some() {
                if let Err(e) = fins.shut_down() {
                    log::error!("could not turn the fins off: {e}");
                }
                std::thread::sleep(STOP_GRACE);
                log::info!("stopped on request while waiting");
                notifier.stopping();
                std::process::exit(0);
            }
        })
        .map(drop)
        .context("cannot start the stop-grace thread")
}

/// One line per cycle: what a user watching the fish wants to see.
fn describe(report: &CycleReport, truths: Option<&TruthLog>) -> String {
    let r = &report.record;
    let truth = truths.and_then(TruthLog::last);
    let position = match (r.fix.position_m, &r.fix.error_m) {
        (Some(p), Some(e)) => {
            let true_error = truth
                .map(|t| format!(" (true error {:.1} cm)", distance(p, t.position_m) * 100.0))
                .unwrap_or_default();
            format!(
                "at ({:+.3}, {:+.3}, {:+.3}) m ±{:.1} cm{true_error}",
                p[0],
                p[1],
                p[2],
                e.horizontal_95 * 100.0
            )
        }
        _ => format!("no fix: {}", r.fix.reason.as_deref().unwrap_or("unknown")),
    };
    let command = match (&r.fix.command, truth.and_then(|t| t.command)) {
        (Some(c), _) => format!(
            "{} ({:.0} dB, margin {:.0} dB)",
            format!("{:?}", c.command).to_lowercase(),
            c.snr_db,
            c.margin_db
        ),
        (None, Some(sent)) => format!("none (missed {sent:?})").to_lowercase(),
        (None, None) => "none".into(),
    };
    let burst = match &r.burst {
        Some(b) if !b.heard.crc_ok => format!("  burst for {}: CRC bad", b.heard.address),
        Some(b) => format!(
            "  burst for {}: {} {} s, {}",
            b.heard.address,
            b.heard.command.map_or("?", |c| c.name()),
            b.heard.parameter.unwrap_or(0),
            if b.obeyed { "obeyed" } else { "not obeyed" }
        ),
        None => String::new(),
    };
    let on = |b: bool| if b { "on " } else { "off" };
    let mut line = format!(
        "#{:<4} {}  {:<9}  {position}  clock {:+.3} ms {:+.1} ppm{}  command {command}{burst}  fins tail {} left {} right {}",
        r.cycle,
        r.time_utc,
        r.state.name(),
        r.clock.offset_s * 1e3,
        r.clock.drift_ppm,
        if r.clock.window_moved { " (window moved)" } else { "" },
        on(r.fins.tail),
        on(r.fins.left),
        on(r.fins.right),
    );
    if let Some(e) = &report.sink_error {
        line.push_str(&format!("  [results log: {e}]"));
    }
    line
}
