//! The `fishloc` command: thin wrappers over the library, one function per subcommand.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand, ValueEnum};

mod calibrate;
mod check;
mod tools;

use fishloc::config::{Config, FRESH_WATER_KG_M3};
use fishloc::core::arrivals::LocateHints;
use fishloc::core::burst::demodulator::BurstReceiver;
use fishloc::core::command::{CommandBank, CommandHearing};
use fishloc::core::depth::{sound_speed_in_range_m_s, STANDARD_GRAVITY_M_S2};
use fishloc::core::pipeline::{Locator, Verdict};
use fishloc::core::report::FixRecord;
use fishloc::core::solution::{DepthMeasurement, PreviousFix};
use fishloc::core::sound_speed::{SoundSpeed, SoundSpeedSource};
use fishloc::io::wav::{self, OutputFormat};
use fishloc::sim::tank::{Scenario, TankSimulator};

mod run;

#[derive(Parser)]
#[command(
    name = "fishloc",
    version,
    about = "Acoustic self-localization for robot fish with one microphone"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Locate the receiver in recordings: one JSON FIX record per file on stdout, with the command
    /// chirp heard from each fix's transmission start (none without a fix: stderr says so).
    Locate {
        /// Configuration file (default: the built-in authors' tank, config/fishloc.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Where the transmission starts in each recording, seconds after its first sample
        /// (default: capture.pre_roll_s). Only settles which chirp is which when an end speaker is silent.
        #[arg(long, allow_hyphen_values = true)]
        expect_start_s: Option<f64>,
        /// Receiver sample-clock error in ppm, if known.
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        drift_ppm: f64,
        /// The receiver's depth below the water surface (m), e.g. from a pressure sensor: taken as
        /// z = tank depth - D (the tank full to its rim, so the surface is at the tank's depth),
        /// one more measurement of the fix, so three speakers give one (`"mode":"depth_aided"`).
        /// The same depth applies to every recording given. Without it a fix needs four speakers.
        #[arg(long, value_name = "D", allow_hyphen_values = true)]
        depth_m: Option<f64>,
        /// 1-sigma of --depth-m (m).
        #[arg(
            long,
            value_name = "S",
            default_value_t = 0.02,
            requires = "depth_m",
            allow_hyphen_values = true
        )]
        depth_sigma_m: f64,
        /// The water's temperature (°C, 0-40), e.g. from the pressure sensor: the recordings are
        /// located at the speed of sound there (UNESCO / Chen–Millero, with `depth.salinity_ppt`,
        /// fresh water without a [depth] section, at --depth-m's pressure) instead of
        /// `sound_speed_m_s`.
        #[arg(long, value_name = "T", allow_hyphen_values = true)]
        water_temp_c: Option<f64>,
        /// Where the receiver was last known to be and how far from there it can be now (m):
        /// X,Y,Z,REACH_M (its error plus the distance it can have moved since). With four
        /// speakers two positions can fit the pseudoranges and both lie in the tank; the one
        /// alone within REACH_M of X,Y,Z is then the fix, and without that the record says
        /// `ambiguous` and names both. It only chooses, never moves a fix. Applies to every
        /// recording given.
        #[arg(long, value_name = "X,Y,Z,REACH_M", value_parser = parse_previous_fix, allow_hyphen_values = true)]
        previous_fix: Option<PreviousFix>,
        /// Also draw each recording's matched-filter output to DIR/<name>.png.
        #[arg(long, value_name = "DIR")]
        #[cfg_attr(not(feature = "tools"), arg(hide = true))]
        plot: Option<PathBuf>,
        /// Recordings (WAV: 16/24/32-bit integer or 32-bit float, any channel count).
        #[arg(required = true)]
        recordings: Vec<PathBuf>,
    },
    /// Learn each speaker's received pulse from recordings of this rig and write a calibration
    /// file (TOML) for `chirp.calibration`: the refinement then fits each speaker's chirps with its
    /// own pulse instead of the transmitted template (docs/ACCURACY.md, "Learning each speaker's
    /// pulse"). Each recording is located, and the chirps whose refit was kept in a fix (neither
    /// clipped nor left out) are used; stderr says why a recording gave nothing.
    Calibrate {
        /// Configuration file of the rig (default: the built-in authors' tank).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Where each recording was made: a text file of lines `FILE X Y Z` (metres, `#` starts
        /// a comment; FILE as given here, or its file name). Each speaker's delay (its
        /// transducer, cable and channel, and with four speakers the sample clock's trend over
        /// the sequence) is learnt with its pulse. Required: learnt from the recordings' own
        /// fixes instead, the pulses made the simulator's fixes worse as often as better
        /// (`fishloc eval --calibrate`), so that is not offered.
        #[arg(long, value_name = "FILE")]
        positions: PathBuf,
        /// Receiver sample-clock error in ppm during the recordings, if known; locate the
        /// calibrated rig with the same.
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        drift_ppm: f64,
        /// Write the calibration here.
        #[arg(short, long)]
        output: PathBuf,
        /// Recordings of this rig (WAV, as `locate` takes them), at many positions.
        #[arg(required = true)]
        recordings: Vec<PathBuf>,
    },
    /// Write a simulated recording of the configured tank.
    Simulate {
        #[arg(long)]
        config: Option<PathBuf>,
        /// True receiver position X,Y,Z in metres.
        #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
        position: [f64; 3],
        /// Signal-to-noise ratio of the direct paths in the recording (dB).
        #[arg(long, default_value_t = 30.0, allow_hyphen_values = true)]
        snr_db: f64,
        /// Receiver clock error (s): the transmission appears this much later in the window.
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        clock_offset_s: f64,
        /// Receiver sample-clock error (ppm).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        drift_ppm: f64,
        /// Surface, floor and wall reflections.
        #[arg(long, value_enum, default_value_t = OnOff::On)]
        multipath: OnOff,
        /// Noise seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Silence these speakers (0-based play order), e.g. --silent 0 --silent 3.
        #[arg(long)]
        silent: Vec<usize>,
        /// What the simulated rig adds, as `eval --effects` names it (one case).
        #[arg(long, value_parser = parse_effects)]
        effects: Option<Cases>,
        /// The seed the rig's effects are drawn from.
        #[arg(long, default_value_t = 0)]
        rig_seed: u64,
        /// What the command speaker plays after the sequence, as a schedule line without its
        /// time: `left`, or a burst `<robot id|all> <command> [seconds]` (period index 0), under
        /// commands.scheme as `fishloc transmit` would play it.
        #[arg(long, value_name = "ORDER")]
        command: Option<String>,
        /// Sample layout of the output file.
        #[arg(long, default_value = "s32-stereo", value_parser = format_parser())]
        format: OutputFormat,
        /// Output WAV file.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Simulate one recording in the built-in tank, locate it, and print the fix and its true error.
    Demo {
        #[arg(long)]
        config: Option<PathBuf>,
        /// True receiver position X,Y,Z in metres.
        #[arg(long, value_parser = parse_point, allow_hyphen_values = true, default_value = "0.77,-0.77,1.87")]
        position: [f64; 3],
        #[arg(long, default_value_t = 20.0, allow_hyphen_values = true)]
        snr_db: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// The robot daemon: wake on the transmitter's schedule, capture, locate, track the clock,
    /// obey command chirps, drive the fins, append one JSON line per cycle to the results log.
    ///
    /// With audio.backend = "wav" it replays the recordings through the same daemon on a replay
    /// clock, as fast as they are located (or at --speed): at their start times when they carry
    /// them (a sidecar REC.wav.json `{"start_utc": "<RFC 3339>"}`, or a UTC time in the name such
    /// as rec-20261218T013000Z.wav; a gap is silence), else one per period, each begun at an
    /// unmoved window's opening. Pick the fins with --fins (e.g. logged, on a PC).
    Run {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Run on the simulated tank with simulated fins and a simulated, drifting receiver
        /// clock (no hardware), printing each cycle.
        #[arg(long)]
        sim: bool,
        /// Where fin levels go (default: fins.output; simulated with --sim): gpio, simulated
        /// (in memory) or logged (each pin change in the log).
        #[arg(long, value_parser = fin_output_parser())]
        fins: Option<fishloc::config::FinOutputKind>,
        /// Simulated (or replayed, with audio.backend = "wav") seconds per real second with --sim
        /// (or audio.backend = "sim"); 0 runs as fast as it computes.
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        speed: f64,
        /// Stop after this many cycles (default: 30 on the simulated tank, no limit otherwise).
        #[arg(long)]
        cycles: Option<u64>,
        /// Results log (default: output.results_log from the config).
        #[arg(long)]
        results: Option<PathBuf>,
        /// Simulated receiver clock drift (ppm).
        #[arg(long, default_value_t = 50.0, allow_hyphen_values = true)]
        sim_drift_ppm: f64,
        /// Simulated receiver clock offset at the start (s).
        #[arg(long, default_value_t = 0.03, allow_hyphen_values = true)]
        sim_clock_offset_s: f64,
        /// Send [chrony] the simulated or replayed clock's offsets too (for tests): they are not
        /// the system clock's, so without this a simulated run or a replay sends chrony nothing.
        #[arg(long)]
        chrony_from_sim: bool,
        /// With --sim: the simulated transmitter plays this command schedule (the file of
        /// `transmit --commands`: single chirps and bursts for a robot or all, as
        /// commands.scheme says) instead of a single chirp every third period.
        #[arg(long, value_name = "FILE")]
        sim_schedule: Option<PathBuf>,
    },
    /// Drive every fin pin off on the GPIO (for systemd's ExecStopPost).
    ///
    /// Reads only the config's [fins] section, so an invalid edit elsewhere does not keep the
    /// fins running; exits non-zero, the pins left as they were, when [fins] itself is unusable.
    /// Off from power-on, before Linux runs: /boot/firmware/config.txt `gpio=17,27,22=op,dl`
    /// (drive low) with active_high = true, `gpio=17,27,22=op,dh` (drive high) with false,
    /// with your [fins] pins.
    FinsOff {
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Write this binary's man pages (fishloc.1 and one per command) into a folder: the
    /// packages ship them, made by the very binary they ship.
    #[command(hide = true)]
    Man {
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// What the results log says of the robot: tracking or searching, the last fix's age and
    /// quality, the clock's offset and drift, capture overruns, commands obeyed.
    Status {
        #[arg(long)]
        config: Option<PathBuf>,
        /// The results log (default: the config's output.results_log).
        #[arg(long)]
        results: Option<PathBuf>,
        /// One JSON object instead of a sentence.
        #[arg(long)]
        json: bool,
    },
    /// Does the robot hear the transmitter? Records one window from the microphone (--record) or
    /// reads a recording, and reports its level (peak and RMS in dBFS, clipped samples, DC
    /// offset), each speaker's chirp (arrival, SNR, margin over the detector's threshold), the
    /// fix if one was possible, and gain advice. The window is a whole period and more by
    /// default, searched whole: no synchronised clock needed.
    Check {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Record from the microphone (audio.device, or --device; needs `--features alsa`).
        #[arg(long, conflicts_with = "recording", required_unless_present = "recording")]
        record: bool,
        /// The ALSA capture device (default: audio.device).
        #[arg(long, requires = "record")]
        device: Option<String>,
        /// Seconds to record (default: schedule.period_s + capture.window_s, a search window).
        #[arg(long, requires = "record", allow_hyphen_values = true)]
        seconds: Option<f64>,
        /// Also write the recorded frames here (S32 WAV, as the device delivered them).
        #[arg(long, value_name = "WAV", requires = "record")]
        save: Option<PathBuf>,
        /// One JSON object instead of sentences.
        #[arg(long)]
        json: bool,
        /// A recording to check instead of the microphone (WAV).
        recording: Option<PathBuf>,
    },
    /// Accuracy evaluation on the paper's positions at several SNRs, multipath on, or with
    /// --dataset on recordings with ground truth (prints figures).
    Eval {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Score `locate` on the recordings in DIR instead (truth.jsonl, geometry JSON files:
        /// docs/DATASETS.md); each geometry goes on top of --config or the built-in configuration.
        #[arg(long, value_name = "DIR")]
        dataset: Option<PathBuf>,
        /// Also print one line per recording with --dataset; on the simulator, the arrival errors
        /// by how each arrival was timed, and one line per fix wrong and presented as good, with
        /// the `simulate` arguments that make it again.
        #[arg(long)]
        list: bool,
        /// Seeds per position and SNR.
        #[arg(long, default_value_t = 5)]
        seeds: u64,
        /// SNRs to evaluate (dB).
        #[arg(long, value_delimiter = ',', default_value = "40,20,10", allow_hyphen_values = true)]
        snr_db: Vec<f64>,
        /// Simulate a tank this much wider (m: cylinder radius, or each half-width of a box)
        /// than configured, to see what a misjudged geometry costs.
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        tank_wider_m: f64,
        /// Simulate water this much deeper (m) than configured.
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        tank_deeper_m: f64,
        /// What the simulated rig adds, one table per case: effect names combine (`mic,clock`);
        /// `all`, `each` (each alone, then all), `review` (the review's presets), or a preset.
        /// Effects: speaker, mic, reverb, scatter, clock, pink, tank. See src/sim/rig.rs.
        #[arg(long, value_parser = parse_effects)]
        effects: Option<Cases>,
        /// Seeds and positions: paper (the paper's positions exactly; the default without
        /// --effects), tuning (tune on these), report (the default with --effects and with
        /// --commands, which takes tuning or report).
        #[arg(long, value_parser = parse_seed_set)]
        seed_set: Option<fishloc::sim::eval::SeedSet>,
        /// Simulate a receiver sample clock this much fast (ppm; negative: slow), not hinted.
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        sample_clock_ppm: f64,
        /// Instead: this many disturbed windows without a transmission (clicks, onsets, knocks,
        /// hum; none may give a fix), then the paper's positions `--seeds` times with the same
        /// disturbances on top, beside clean.
        #[arg(long)]
        negatives: Option<usize>,
        /// Instead: the command burst (docs/COMMANDS.md): its packet error rate at 0-30 dB
        /// (`--seeds` rigs with every effect, per paper position), then this many windows each
        /// of noise, clicks and periodic interference, and a hundredth as many bursts for other
        /// robots: how many robot 0 would obey.
        #[arg(long, value_name = "WINDOWS")]
        commands: Option<usize>,
        /// Instead: every position with every speaker heard, then with each silent in turn,
        /// located without a depth and with the true z plus --depth-bias-m plus Gaussian noise of
        /// this 1-sigma (m): the depth-aided fixes' errors and 95 % coverage. Takes --seeds,
        /// --snr-db, --effects (one case) and --seed-set.
        #[arg(
            long,
            value_name = "SIGMA_M",
            conflicts_with = "negatives",
            allow_hyphen_values = true
        )]
        depth_aided: Option<f64>,
        /// With --depth-aided: a depth gauge this far off (m; positive: reads the receiver higher).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, requires = "depth_aided")]
        depth_bias_m: f64,
        /// Instead: the tracking filter on a fish swimming for this many 10 s cycles (the
        /// derivation's steady state first). Pseudoranges from the measurement model, or with
        /// --effects (one case) rendered and located at the first --snr-db. docs/TRACKING.md.
        #[arg(long, value_name = "CYCLES", conflicts_with_all = ["negatives", "depth_aided"])]
        track: Option<usize>,
        /// Instead: recordings at 30 dB scaled by gains up to 1000 and clamped at full scale
        /// (docs/ACCURACY.md, "Clipped chirps used"). `timing`: how far clipping moves each
        /// clipped chirp's arrival, by samples clipped (tuning set by default); `timing-washout`:
        /// the same for the near chirp of a receiver 0.3 m from each speaker; `fixes`: per gain
        /// the fixes, their 95 % coverage, wrong and presented as good, and the refusals (report
        /// set by default; --list lists the wrong ones and those with a speaker excluded);
        /// `fixes-five-speakers`: the same with a fifth speaker. Takes --seeds, --effects (one
        /// case; none by default) and --seed-set.
        #[arg(
            long,
            value_enum,
            value_name = "PROBE",
            conflicts_with_all = ["negatives", "commands", "depth_aided", "track"]
        )]
        clipping: Option<ClippingProbe>,
        /// Instead: each position with each speaker's direct path in turn scaled by this factor
        /// (0-1; the fish's own body or a fitting in the way, its reflections untouched), at each
        /// --snr-db: the fixes, their 95 % coverage, those wrong and presented as good (--list
        /// lists them) and the refusals (docs/ACCURACY.md, "A shadowed direct path"). Takes
        /// --seeds, --effects (one case; none by default) and --seed-set (report by default).
        #[arg(
            long,
            value_name = "FACTOR",
            value_parser = parse_shadow_factor,
            allow_hyphen_values = true,
            conflicts_with_all = ["negatives", "commands", "depth_aided", "track", "clipping"]
        )]
        shadowed: Option<f64>,
        /// Instead: calibrate each rig's pulses (`fishloc calibrate`) from N recordings at random
        /// positions (20 dB), with those positions known and from their own fixes, then locate
        /// every position at each --snr-db with the template and with each calibration
        /// (docs/ACCURACY.md, "Learning each speaker's pulse"). Takes --seeds, --effects (one
        /// case; every effect by default) and --seed-set (report by default).
        #[arg(
            long,
            value_name = "N",
            conflicts_with_all = ["negatives", "commands", "depth_aided", "track", "clipping", "shadowed"]
        )]
        calibrate: Option<usize>,
    },
    /// Build the transmitter file (--write) and/or play it on every scheduled period (--play, Pi 4).
    Transmit {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Write the N-channel 16-bit transmitter file here.
        #[arg(long, required_unless_present = "play")]
        write: Option<PathBuf>,
        /// Play the sequence on [transmit].device at every period of [schedule] (needs `--features alsa`).
        #[arg(long)]
        play: bool,
        /// What follows every sequence: a single chirp `forward`, `left` or `right`, or a burst
        /// `"<robot id|all> <command> [seconds]"` (commands.scheme bursts or both; --write gives
        /// it period index 0).
        #[arg(long, value_name = "ORDER", conflicts_with = "commands")]
        command: Option<String>,
        /// Command schedule file: lines `<period index or RFC 3339 UTC time> <forward|left|right|none>`,
        /// or `<period index or RFC 3339 UTC time> <robot id|all> <command> [seconds]` for a burst.
        #[arg(long)]
        commands: Option<PathBuf>,
        /// Stop after this many periods (default: run until stopped).
        #[arg(long)]
        cycles: Option<u64>,
    },
    /// Geometry planner: GDOP and solver convergence over the tank volume for the configured speakers.
    Gdop {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Grid spacing (m).
        #[arg(long, default_value_t = 0.1, allow_hyphen_values = true)]
        resolution: f64,
        /// Solver start guess X,Y,Z (m).
        #[arg(long, value_parser = parse_point, default_value = "0,0,1", allow_hyphen_values = true)]
        start: [f64; 3],
        /// Write every grid cell (x, y, z, GDOP, converged) here.
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Draw horizontal slices coloured by GDOP here.
        #[arg(long)]
        #[cfg_attr(not(feature = "tools"), arg(hide = true))]
        png: Option<PathBuf>,
        /// Also find the single speaker move that most enlarges the volume where fishloc's own
        /// solver gives a unique fix (no previous fix needed).
        #[arg(long)]
        suggest: bool,
    },
    /// Draw a recording (its matched-filter output, threshold and detected first arrivals) or a
    /// results log (the track in XY and against time) as a PNG.
    ///
    /// Which of the two INPUT is, is told by its content: a file that starts with a RIFF (or RF64)
    /// header is a WAV recording; anything else is read as a results log (JSON lines, one per daemon
    /// cycle, docs/RECORDS.md). A results log is drawn with its logged fixes, the tracking filter
    /// re-run over its pseudoranges and the offline (RTS) smoothed track, with 95 % ellipses and bands
    /// (docs/TRACKING.md); a progress bar shows on stderr while a long log is read, when stderr is a
    /// terminal.
    #[cfg(feature = "tools")]
    Plot {
        #[arg(long)]
        config: Option<PathBuf>,
        /// A WAV recording or a results log.
        #[arg(value_name = "RECORDING|LOG")]
        input: PathBuf,
        #[arg(short, long)]
        output: PathBuf,
        /// Results log only: draw the 95 % ellipses on every Nth cycle.
        #[arg(long, default_value_t = 10)]
        every: usize,
    },
    /// Run the tracking filter over a results log and smooth its track offline (RTS): one JSON line
    /// per cycle with a track (class SMOOTHED, fields in docs/TRACKING.md).
    Smooth {
        #[arg(long)]
        config: Option<PathBuf>,
        /// The results log (JSON lines, docs/RECORDS.md).
        log: PathBuf,
        /// Write the smoothed track here (default: stdout).
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
}

/// `eval --clipping`: which measurement of src/sim/clip_eval.rs.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ClippingProbe {
    Timing,
    TimingWashout,
    Fixes,
    FixesFiveSpeakers,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum OnOff {
    On,
    Off,
}

/// `--effects`: one value holding several cases (a bare Vec would make clap take several values).
#[derive(Clone)]
struct Cases(Vec<fishloc::sim::eval::RigCase>);

fn parse_effects(s: &str) -> Result<Cases, String> {
    fishloc::sim::eval::RigCase::parse_list(s).map(Cases)
}

fn parse_seed_set(s: &str) -> Result<fishloc::sim::eval::SeedSet, String> {
    fishloc::sim::eval::SeedSet::parse(s)
        .ok_or_else(|| format!("unknown seed set `{s}`: expected paper, tuning or report"))
}

fn parse_point(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|e| format!("`{p}`: {e}")))
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([*x, *y, *z]),
        _ => Err(format!("expected three finite numbers X,Y,Z, got `{s}`")),
    }
}

/// `--previous-fix X,Y,Z,REACH_M`: a finite position and a finite reach, not negative.
fn parse_previous_fix(s: &str) -> Result<PreviousFix, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|e| format!("`{p}`: {e}")))
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [x, y, z, reach] if v.iter().all(|c| c.is_finite()) && *reach >= 0.0 => Ok(PreviousFix {
            position_m: [*x, *y, *z],
            within_m: *reach,
        }),
        [_, _, _, reach] if v.iter().all(|c| c.is_finite()) => Err(format!(
            "the reach {reach} m must not be negative (how far the receiver can be now)"
        )),
        _ => Err(format!(
            "expected four finite numbers X,Y,Z,REACH_M in metres, got `{s}`"
        )),
    }
}

/// The config at `path` (its errors name the file), or the built-in one.
fn load_config(path: Option<&Path>) -> anyhow::Result<Config> {
    match path {
        Some(p) => Ok(fishloc::io::config_file::load(p)?),
        None => Ok(Config::default()),
    }
}

/// `status`: the results log at `path`, summarised now.
fn status(path: PathBuf, json: bool) -> anyhow::Result<()> {
    let log =
        std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read the results log", path.display()))?;
    let now_s = chrono::Utc::now().timestamp_millis() as f64 / 1e3;
    let status = fishloc::robot::status::Status::of_log(&log, now_s).with_context(|| path.display().to_string())?;
    if json {
        println!("{}", serde_json::to_string(&status)?);
    } else {
        println!("{status}");
    }
    Ok(())
}

/// `fins-off`: only `[fins]` is read (see `FinsConfig::from_config_text`).
#[cfg(feature = "gpio")]
fn fins_off(path: Option<&Path>) -> anyhow::Result<()> {
    let fins = match path {
        Some(p) => fishloc::io::config_file::load_fins(p)
            .context("the fin pins were NOT driven off: no usable [fins] section")?,
        None => Config::default().fins,
    };
    fishloc::robot::fins::fins_off(&fins).context("the fin pins were NOT driven off")
}

/// Whether stderr is the journal's stream: systemd then sets `JOURNAL_STREAM` to its
/// `device:inode` (systemd.exec(5)). A child whose stderr was redirected inherits the variable
/// with another stream's numbers, so both are compared.
fn stderr_is_journal() -> bool {
    use std::os::fd::AsFd;
    use std::os::unix::fs::MetadataExt;
    let Some(stream) = std::env::var_os("JOURNAL_STREAM") else {
        return false;
    };
    let Some((device, inode)) = stream.to_str().and_then(|s| s.split_once(':')) else {
        return false;
    };
    let Ok(stderr) = std::io::stderr().as_fd().try_clone_to_owned() else {
        return false;
    };
    std::fs::File::from(stderr)
        .metadata()
        .is_ok_and(|m| device.parse() == Ok(m.dev()) && inode.parse() == Ok(m.ino()))
}

/// The sd-daemon(3) prefix journald reads a line's priority from (and strips).
fn syslog_prefix(level: log::Level) -> &'static str {
    match level {
        log::Level::Error => "<3>",
        log::Level::Warn => "<4>",
        log::Level::Info => "<6>",
        log::Level::Debug | log::Level::Trace => "<7>",
    }
}

/// `text` with `prefix` before each of its lines: journald stores every line as its own entry,
/// so a multi-line message (a TOML error's excerpt) keeps its priority on each.
fn prefixed_lines(prefix: &str, text: &str) -> String {
    text.lines().map(|line| format!("{prefix}{line}\n")).collect()
}

/// env_logger's plain lines on a terminal or file; to the journal, each line led by its syslog
/// priority (so `journalctl -p warning` finds warnings) and without a timestamp (journald adds
/// one). Returns whether stderr is the journal.
fn init_logging() -> bool {
    use std::io::Write;
    let journal = stderr_is_journal();
    let mut builder = env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info"));
    if journal {
        builder.format(|buf, record| {
            let text = format!("{} {}: {}", record.level(), record.target(), record.args());
            buf.write_all(prefixed_lines(syslog_prefix(record.level()), &text).as_bytes())
        });
        // The default hook's lines carry no priority (the journal files them as info).
        std::panic::set_hook(Box::new(|info| {
            let backtrace = std::backtrace::Backtrace::capture();
            let captured = backtrace.status() == std::backtrace::BacktraceStatus::Captured;
            eprint!(
                "{}",
                journal_panic_lines(&info.to_string(), captured.then(|| backtrace.to_string()))
            );
        }));
    }
    builder.init();
    journal
}

/// A panic's message (and backtrace, when RUST_BACKTRACE asked for one) as journal lines at
/// priority crit, so `journalctl -p err` shows why the daemon restarted.
fn journal_panic_lines(message: &str, backtrace: Option<String>) -> String {
    let text = match backtrace {
        Some(trace) => format!("panic: {message}\n{trace}"),
        None => format!("panic: {message}"),
    };
    prefixed_lines("<2>", text.trim_end())
}

fn main() -> ExitCode {
    let journal = init_logging();
    let cli = Cli::parse();
    // One-shot commands end quietly when their reader goes away; `run` and `transmit` do not.
    if !matches!(cli.command, Command::Run { .. } | Command::Transmit { .. }) {
        fishloc::robot::sigpipe::end_quietly_on_closed_pipe();
    }
    let result = match cli.command {
        Command::Locate {
            config,
            expect_start_s,
            drift_ppm,
            depth_m,
            depth_sigma_m,
            water_temp_c,
            previous_fix,
            plot,
            recordings,
        } => locate(
            config.as_deref(),
            LocateOptions {
                expect_start_s,
                drift_ppm,
                depth: depth_m.map(|d| (d, depth_sigma_m)),
                water_temp_c,
                previous_fix,
            },
            plot.as_deref(),
            &recordings,
        ),
        Command::Calibrate {
            config,
            positions,
            drift_ppm,
            output,
            recordings,
        } => load_config(config.as_deref())
            .and_then(|c| calibrate::run(&c, config.as_deref(), &positions, drift_ppm, &recordings, &output)),
        Command::Simulate {
            config,
            position,
            snr_db,
            clock_offset_s,
            drift_ppm,
            multipath,
            seed,
            silent,
            effects,
            rig_seed,
            command,
            format,
            output,
        } => load_config(config.as_deref()).and_then(|config| {
            let rig = match effects.as_ref().map(|c| c.0.as_slice()) {
                None => Default::default(),
                Some([case]) => case.rig(rig_seed, &config),
                Some(_) => bail!("--effects names several cases; simulate renders one (combine effects: mic,clock)"),
            };
            let scenario = Scenario {
                snr_db,
                clock_offset_s,
                drift_ppm,
                multipath: multipath == OnOff::On,
                seed,
                silent_speakers: silent,
                extra: command
                    .map(|order| command_emissions(&config, &order))
                    .transpose()?
                    .unwrap_or_default(),
                ..Scenario::at(position)
            };
            simulate(&config, rig, &scenario, format, &output)
        }),
        Command::Demo {
            config,
            position,
            snr_db,
            seed,
        } => load_config(config.as_deref()).and_then(|config| demo(&config, position, snr_db, seed)),
        Command::Run {
            config,
            sim,
            fins,
            speed,
            cycles,
            results,
            sim_drift_ppm,
            sim_clock_offset_s,
            chrony_from_sim,
            sim_schedule,
        } => load_config(config.as_deref()).and_then(|config| {
            let options = run::RunOptions {
                sim,
                fins,
                speed,
                cycles,
                results,
                sim_drift_ppm,
                sim_clock_offset_s,
                chrony_from_sim,
                sim_schedule,
            };
            run::run(config, &options)
        }),
        Command::Status { config, results, json } => load_config(config.as_deref())
            .and_then(|config| status(results.unwrap_or_else(|| config.output.results_log.into()), json)),
        Command::Man { out } => write_man_pages(&out),
        Command::Check {
            config,
            record: _,
            device,
            seconds,
            save,
            json,
            recording,
        } => load_config(config.as_deref()).and_then(|config| {
            let options = check::CheckOptions {
                recording,
                device,
                seconds,
                save,
                json,
            };
            check::check(&config, &options)
        }),
        #[cfg(feature = "gpio")]
        Command::FinsOff { config } => fins_off(config.as_deref()),
        #[cfg(not(feature = "gpio"))]
        Command::FinsOff { .. } => Err(anyhow::anyhow!(
            "this fishloc was built without the `gpio` feature: `fins-off` drives the fin pins on the GPIO; \
             build with `--features gpio` (the robot's `--features robot` has it)"
        )),
        Command::Eval {
            config,
            dataset: Some(dir),
            list,
            ..
        } => load_config(config.as_deref()).and_then(|config| eval_dataset(&config, &dir, list)),
        Command::Eval {
            config,
            dataset: None,
            seeds,
            snr_db,
            tank_wider_m,
            tank_deeper_m,
            effects,
            seed_set,
            sample_clock_ppm,
            negatives,
            commands,
            depth_aided,
            depth_bias_m,
            track,
            clipping,
            shadowed,
            calibrate,
            list,
        } => load_config(config.as_deref()).and_then(|config| {
            if let Some(windows) = commands {
                use fishloc::sim::burst_eval;
                let set = seed_set.unwrap_or(fishloc::sim::eval::SeedSet::Report);
                let base = burst_eval::seed_base(set).map_err(anyhow::Error::msg)?;
                let packets = burst_eval::packet_errors(&config, &burst_eval::SNRS_DB, seeds, base)
                    .context("cannot evaluate command bursts")?;
                let false_commands = burst_eval::false_commands(&config, windows, windows.div_ceil(100), base)
                    .context("cannot evaluate false commands")?;
                println!("seed set {} (from {base})", set.name());
                print!("{}", burst_eval::format_tables(&packets, &false_commands));
                return Ok(());
            }
            if let Some(probe) = clipping {
                return eval_clipping(&config, probe, seeds, effects.map(|c| c.0), seed_set, list);
            }
            if let Some(recordings) = calibrate {
                return eval_calibrated(&config, recordings, &snr_db, seeds, effects.map(|c| c.0), seed_set);
            }
            if let Some(factor) = shadowed {
                return eval_shadowed(&config, factor, &snr_db, seeds, effects.map(|c| c.0), seed_set, list);
            }
            if let Some(cycles) = track {
                return eval_track(&config, cycles, &snr_db, effects.map(|c| c.0), seed_set);
            }
            if let Some(sigma) = depth_aided {
                let depth = (sigma, depth_bias_m);
                return eval_depth_aided(&config, &snr_db, seeds, effects.map(|c| c.0), seed_set, depth);
            }
            if let Some(negatives) = negatives {
                let result = fishloc::sim::disturbance::evaluate(&config, negatives, seeds)
                    .context("cannot evaluate disturbances")?;
                print!("{}", fishloc::sim::disturbance::format_result(&result));
                return Ok(());
            }
            let tank_error = fishloc::sim::eval::TankError {
                wider_m: tank_wider_m,
                deeper_m: tank_deeper_m,
            };
            eval(
                &config,
                &SimulatorEval {
                    snr_db,
                    seeds,
                    tank_error,
                    sample_clock_ppm,
                    cases: effects.map(|c| c.0),
                    seed_set,
                    list,
                },
            )
        }),
        Command::Transmit {
            config,
            write,
            play,
            command,
            commands,
            cycles,
        } => load_config(config.as_deref()).and_then(|config| {
            tools::transmit(
                &config,
                write.as_deref(),
                play,
                command.as_deref(),
                commands.as_deref(),
                cycles,
            )
        }),
        Command::Gdop {
            config,
            resolution,
            start,
            csv,
            png,
            suggest,
        } => load_config(config.as_deref())
            .and_then(|config| tools::gdop(&config, resolution, start, csv.as_deref(), png.as_deref(), suggest)),
        #[cfg(feature = "tools")]
        Command::Plot {
            config,
            input,
            output,
            every,
        } => load_config(config.as_deref()).and_then(|config| tools::plot(&config, &input, &output, every)),
        Command::Smooth { config, log, output } => {
            load_config(config.as_deref()).and_then(|config| tools::smooth(&config, &log, output.as_deref()))
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            // `{:#}`: every context and cause on one line. The library's errors quote an underlying
            // error in their message and do not return it from `source()`, so none is printed twice.
            let prefix = if journal { syslog_prefix(log::Level::Error) } else { "" };
            eprint!("{}", prefixed_lines(prefix, &format!("fishloc: {error:#}")));
            ExitCode::FAILURE
        }
    }
}

/// What `locate` is told of the recordings beside them.
struct LocateOptions {
    expect_start_s: Option<f64>,
    drift_ppm: f64,
    /// --depth-m and --depth-sigma-m, below the surface.
    depth: Option<(f64, f64)>,
    water_temp_c: Option<f64>,
    previous_fix: Option<PreviousFix>,
}

fn locate(
    config: Option<&Path>,
    options: LocateOptions,
    plot_dir: Option<&Path>,
    recordings: &[PathBuf],
) -> anyhow::Result<()> {
    let LocateOptions {
        expect_start_s,
        drift_ppm,
        depth,
        water_temp_c,
        previous_fix,
    } = options;
    tools::refuse_png_without_tools("locate --plot", plot_dir.is_some())?;
    let config = load_config(config)?;
    let sound_speed = water_temp_c
        .map(|t| water_sound_speed(&config, t, depth.map_or(0.0, |(d, _)| d)))
        .transpose()?;
    let depth = depth
        .map(|(d, sigma)| depth_measurement(&config, d, sigma))
        .transpose()?;
    if let Some(dir) = plot_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let mut locator = Locator::new(&config.setup());
    if let Some(speed) = sound_speed {
        locator.set_sound_speed(speed)?;
    }
    let mut commands = CommandBank::new(&config.setup());
    let mut bursts = config
        .commands
        .scheme
        .bursts()
        .then(|| BurstReceiver::new(&config.setup()));
    let mut hints = LocateHints::from_setup(&config.setup());
    hints.sample_clock_ppm = drift_ppm;
    if let Some(s) = expect_start_s {
        hints.expected_start_s = s;
    }
    hints.depth = depth;
    hints.previous_fix = previous_fix;
    let mut samples = Vec::with_capacity(config.window_samples());
    let mut reader = wav::RecordingReader::default();
    let mut failures = Vec::new();
    for path in recordings {
        match reader.read(path, &config, &mut samples) {
            Ok(info) => {
                let outcome = locator.locate_capture(&samples, &info, &hints);
                let command = commands.hear(&samples, &outcome, hints.sample_clock_ppm);
                if command == CommandHearing::NoFix {
                    eprintln!(
                        "fishloc: {}: no command reported: {}",
                        path.display(),
                        CommandHearing::NO_FIX
                    );
                }
                let record = FixRecord::new(&outcome, Some(path.display().to_string()), info.clipped_samples)
                    .with_command(command.detected())
                    .with_burst(
                        bursts
                            .as_mut()
                            .and_then(|b| b.hear(&samples, &outcome, hints.sample_clock_ppm).heard()),
                    );
                println!("{}", record.to_json_line());
                #[cfg(feature = "tools")]
                if let Some(dir) = plot_dir {
                    let png = tools::plot_path(dir, path);
                    if let Err(e) = fishloc::tools::plot::plot_recording(&config, &samples, &outcome, &hints, &png) {
                        eprintln!("fishloc: {e}");
                        failures.push(path.display().to_string());
                    }
                }
            }
            Err(e) => {
                eprintln!("fishloc: {e}");
                failures.push(path.display().to_string());
            }
        }
    }
    if !failures.is_empty() {
        bail!(
            "{} of {} recording(s) could not be read or plotted",
            failures.len(),
            recordings.len()
        );
    }
    Ok(())
}

/// The speed of sound in water at `temperature_c`, `depth_m` below the surface, of
/// `depth.salinity_ppt` (fresh without a [depth] section).
fn water_sound_speed(config: &Config, temperature_c: f64, depth_m: f64) -> anyhow::Result<SoundSpeed> {
    let salinity_ppt = config.depth.as_ref().map_or(0.0, |d| d.salinity_ppt);
    let density_kg_m3 = config
        .depth
        .as_ref()
        .map_or(FRESH_WATER_KG_M3, |d| d.water.density_kg_m3());
    let gauge_bar = depth_m.max(0.0) * density_kg_m3 * STANDARD_GRAVITY_M_S2 / 1e5;
    let Some(m_s) = sound_speed_in_range_m_s(temperature_c, salinity_ppt, gauge_bar) else {
        bail!("--water-temp-c {temperature_c}: outside the sound speed equation's 0 to 40 °C");
    };
    Ok(SoundSpeed {
        m_s,
        source: SoundSpeedSource::WaterTemperature,
        temperature_c: Some(temperature_c),
    })
}

/// The z of a receiver `depth_m` below the surface of the configured tank, full to its rim.
fn depth_measurement(config: &Config, depth_m: f64, sigma_m: f64) -> anyhow::Result<DepthMeasurement> {
    let tank_depth_m = config.tank.depth_m();
    if !depth_m.is_finite() || depth_m < 0.0 {
        bail!("--depth-m {depth_m}: the depth below the surface must be a finite number >= 0");
    }
    if depth_m > tank_depth_m {
        bail!("--depth-m {depth_m}: deeper than the configured tank ({tank_depth_m} m)");
    }
    if !(sigma_m.is_finite() && sigma_m > 0.0) {
        bail!("--depth-sigma-m {sigma_m}: the depth's 1-sigma must be a positive number of metres");
    }
    Ok(DepthMeasurement {
        z_m: tank_depth_m - depth_m,
        sigma_m,
    })
}

fn eval_dataset(config: &Config, dir: &Path, list: bool) -> anyhow::Result<()> {
    use fishloc::sim::dataset_eval;
    let dataset = fishloc::io::dataset::load(dir, config)?;
    let located = dataset_eval::locate_all(&dataset)?;
    let truths: Vec<_> = dataset.recordings.iter().map(|r| r.truth.clone()).collect();
    println!(
        "dataset {}: {} recordings, {} configuration(s)",
        dir.display(),
        truths.len(),
        dataset.configs.len()
    );
    print!(
        "{}",
        dataset_eval::format_scores(&dataset_eval::score(&truths, &located), list)
    );
    if list {
        print!("{}", dataset_eval::format_refits(&located));
    }
    Ok(())
}

/// `--fins`: the names [`FinOutputKind::NAMES`](fishloc::config::FinOutputKind::NAMES) gives.
fn fin_output_parser() -> impl clap::builder::TypedValueParser<Value = fishloc::config::FinOutputKind> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(fishloc::config::FinOutputKind::NAMES.map(|(name, _)| name))
        .map(|name| name.parse().expect("a listed name parses"))
}

/// `--format`: the names [`OutputFormat::NAMES`] gives, listed in `--help`.
fn format_parser() -> impl clap::builder::TypedValueParser<Value = OutputFormat> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(OutputFormat::NAMES.map(|(name, _)| name))
        .map(|name| name.parse::<OutputFormat>().expect("a listed name parses"))
}

fn simulate(
    config: &Config,
    rig: fishloc::sim::rig::RigEffects,
    scenario: &Scenario,
    format: OutputFormat,
    output: &Path,
) -> anyhow::Result<()> {
    let mut samples = Vec::new();
    TankSimulator::with_rig(&config.setup(), rig)
        .render(scenario, &mut samples)
        .context("cannot simulate the recording")?;
    Ok(wav::write_mono(output, &samples, config.sample_rate_hz, format)?)
}

/// `simulate --command ORDER`: what the command speaker plays for a schedule line without its
/// time, in period 0.
fn command_emissions(config: &Config, order: &str) -> anyhow::Result<Vec<fishloc::sim::tank::Emission>> {
    use fishloc::tools::transmit::{parse_order, played};
    let Some(scheduled) = parse_order(order, config)? else {
        return Ok(Vec::new());
    };
    let (chirp, burst) = played(config, scheduled, 0);
    let setup = config.setup();
    let chirp = chirp.map(|c| std::sync::Arc::new(fishloc::core::command::command_chirp(&setup, c.fin_command())));
    Ok(fishloc::sim::source::command_emissions(&setup, chirp, burst.as_ref()))
}

/// What `eval` without `--dataset` simulates.
struct SimulatorEval {
    snr_db: Vec<f64>,
    seeds: u64,
    tank_error: fishloc::sim::eval::TankError,
    sample_clock_ppm: f64,
    /// `--effects`; none: the ideal rig's table alone (unchanged output).
    cases: Option<Vec<fishloc::sim::eval::RigCase>>,
    seed_set: Option<fishloc::sim::eval::SeedSet>,
    list: bool,
}

/// `eval`: without `--effects` the ideal rig's table alone; with them one headed table per case;
/// with `--list` each case's wrong fixes presented as good below its table.
fn eval(config: &Config, run: &SimulatorEval) -> anyhow::Result<()> {
    use fishloc::sim::eval::{self, RigCase, SeedSet};
    let ideal = [RigCase::Ideal];
    let (cases, default_set) = match &run.cases {
        Some(cases) => (cases.as_slice(), SeedSet::Report),
        None => (ideal.as_slice(), SeedSet::Paper),
    };
    let set = run.seed_set.unwrap_or(default_set);
    for case in cases {
        let results = eval::evaluate_case(
            config,
            &run.snr_db,
            run.seeds,
            run.tank_error,
            run.sample_clock_ppm,
            case,
            set,
        )
        .context("cannot evaluate")?;
        if run.cases.is_some() {
            print!("{}", eval::format_case(config, run.seeds, case, set, &results));
        } else {
            print!("{}", eval::format_results(&results));
        }
        if run.list {
            print!(
                "{}",
                eval::format_wrong_fixes(config, &results, case, run.sample_clock_ppm)
            );
        }
    }
    Ok(())
}

/// `eval --depth-aided`: one case (the ideal rig on the paper's positions by default, or the one
/// `--effects` names on the report set).
fn eval_depth_aided(
    config: &Config,
    snr_db: &[f64],
    seeds: u64,
    cases: Option<Vec<fishloc::sim::eval::RigCase>>,
    seed_set: Option<fishloc::sim::eval::SeedSet>,
    (depth_sigma_m, depth_bias_m): (f64, f64),
) -> anyhow::Result<()> {
    use fishloc::sim::eval::{RigCase, SeedSet};
    if !depth_bias_m.is_finite() {
        bail!("--depth-bias-m {depth_bias_m}: must be a finite number of metres");
    }
    if !(depth_sigma_m.is_finite() && depth_sigma_m > 0.0) {
        bail!("--depth-aided {depth_sigma_m}: the depth's 1-sigma must be a positive number of metres");
    }
    let (case, default_set) = match one_case(cases.as_deref(), "--depth-aided")? {
        None => (RigCase::Ideal, SeedSet::Paper),
        Some(case) => (case, SeedSet::Report),
    };
    let set = seed_set.unwrap_or(default_set);
    let results = fishloc::sim::depth_eval::evaluate(config, snr_db, seeds, &case, set, depth_sigma_m, depth_bias_m)
        .context("cannot evaluate")?;
    print!(
        "{}",
        fishloc::sim::depth_eval::format_results(&case, set, depth_sigma_m, depth_bias_m, &results)
    );
    Ok(())
}

/// `eval --shadowed`: one case (the ideal rig by default), on the report set unless `--seed-set`
/// says otherwise.
fn eval_shadowed(
    config: &Config,
    factor: f64,
    snr_db: &[f64],
    seeds: u64,
    cases: Option<Vec<fishloc::sim::eval::RigCase>>,
    seed_set: Option<fishloc::sim::eval::SeedSet>,
    list: bool,
) -> anyhow::Result<()> {
    use fishloc::sim::eval::{RigCase, SeedSet};
    use fishloc::sim::shadow_eval;
    let case = one_case(cases.as_deref(), "--shadowed")?.unwrap_or(RigCase::Ideal);
    let set = seed_set.unwrap_or(SeedSet::Report);
    let rows = shadow_eval::evaluate(config, seeds, &case, set, snr_db, factor).context("cannot evaluate")?;
    print!("{}", shadow_eval::format(&case, set, factor, &rows, list));
    Ok(())
}

/// `eval --calibrate`: one case (every effect by default), on the report set unless `--seed-set`
/// says otherwise.
fn eval_calibrated(
    config: &Config,
    recordings: usize,
    snr_db: &[f64],
    seeds: u64,
    cases: Option<Vec<fishloc::sim::eval::RigCase>>,
    seed_set: Option<fishloc::sim::eval::SeedSet>,
) -> anyhow::Result<()> {
    use fishloc::sim::calibration_eval;
    use fishloc::sim::eval::{RigCase, SeedSet};
    let case = match one_case(cases.as_deref(), "--calibrate")? {
        Some(case) => case,
        None => RigCase::parse_list("all").map_err(anyhow::Error::msg)?.remove(0),
    };
    let set = seed_set.unwrap_or(SeedSet::Report);
    let rows = calibration_eval::evaluate(config, seeds, &case, set, snr_db, recordings).context("cannot evaluate")?;
    print!("{}", calibration_eval::format(&case, set, recordings, &rows));
    Ok(())
}

/// The one `--effects` case a probe takes (`None`: none given); several are refused, naming `probe`.
fn one_case(
    cases: Option<&[fishloc::sim::eval::RigCase]>,
    probe: &str,
) -> anyhow::Result<Option<fishloc::sim::eval::RigCase>> {
    match cases {
        None => Ok(None),
        Some([case]) => Ok(Some(case.clone())),
        Some(_) => bail!("{probe} takes one --effects case"),
    }
}

/// `--shadowed`: a factor on an amplitude, 0 to 1.
fn parse_shadow_factor(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        Ok(v) => Err(format!("{v} is not within 0-1")),
        Err(e) => Err(format!("not a number: {e}")),
    }
}

/// `eval --clipping`: one case (the ideal rig by default), on the tuning set for `timing` and the
/// report set for `fixes` unless `--seed-set` says otherwise.
fn eval_clipping(
    config: &Config,
    probe: ClippingProbe,
    seeds: u64,
    cases: Option<Vec<fishloc::sim::eval::RigCase>>,
    seed_set: Option<fishloc::sim::eval::SeedSet>,
    list: bool,
) -> anyhow::Result<()> {
    use fishloc::sim::clip_eval;
    use fishloc::sim::eval::{RigCase, SeedSet};
    let case = one_case(cases.as_deref(), "--clipping")?.unwrap_or(RigCase::Ideal);
    match probe {
        ClippingProbe::Timing | ClippingProbe::TimingWashout => {
            let set = seed_set.unwrap_or(SeedSet::Tuning);
            let placement = match probe {
                ClippingProbe::Timing => clip_eval::Placement::SeedSet,
                _ => clip_eval::Placement::Washout,
            };
            let shifts = clip_eval::timing(config, seeds, &case, set, placement).context("cannot evaluate")?;
            print!("{}", clip_eval::format_timing(&case, set, &shifts));
        }
        ClippingProbe::Fixes | ClippingProbe::FixesFiveSpeakers => {
            let set = seed_set.unwrap_or(SeedSet::Report);
            let five;
            let config = if probe == ClippingProbe::FixesFiveSpeakers {
                five = clip_eval::with_fifth_speaker(config)?;
                &five
            } else {
                config
            };
            let result = clip_eval::fixes(config, seeds, &case, set).context("cannot evaluate")?;
            print!("{}", clip_eval::format_fixes(&case, set, &result, list));
        }
    }
    Ok(())
}

/// `eval --track`: the measurement model by default, rendered recordings with `--effects`.
fn eval_track(
    config: &Config,
    cycles: usize,
    snr_db: &[f64],
    cases: Option<Vec<fishloc::sim::eval::RigCase>>,
    seed_set: Option<fishloc::sim::eval::SeedSet>,
) -> anyhow::Result<()> {
    use fishloc::sim::track_eval::{evaluate, TrackEval};
    let rendered = one_case(cases.as_deref(), "--track")?.map(|case| (case, snr_db.first().copied().unwrap_or(20.0)));
    let run = TrackEval {
        cycles,
        seed_set: seed_set.unwrap_or(fishloc::sim::eval::SeedSet::Report),
        rendered,
    };
    print!("{}", evaluate(config, &run).context("cannot evaluate")?);
    Ok(())
}

fn demo(config: &Config, position: [f64; 3], snr_db: f64, seed: u64) -> anyhow::Result<()> {
    let scenario = Scenario {
        snr_db,
        seed,
        clock_offset_s: 0.0123,
        ..Scenario::at(position)
    };
    let mut samples = Vec::new();
    let truth = TankSimulator::new(&config.setup())
        .render(&scenario, &mut samples)
        .context("cannot simulate the recording")?;
    let mut locator = Locator::new(&config.setup());
    let outcome = locator.locate(&samples, &LocateHints::from_setup(&config.setup()));
    println!(
        "simulated tank: {} speakers, receiver at ({:.3}, {:.3}, {:.3}) m, SNR {snr_db} dB, multipath on",
        config.speakers.len(),
        position[0],
        position[1],
        position[2]
    );
    match &outcome.verdict {
        Verdict::Fix(s) => {
            let e = [
                s.position_m[0] - position[0],
                s.position_m[1] - position[1],
                s.position_m[2] - position[2],
            ];
            let err = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
            println!(
                "fix: ({:.4}, {:.4}, {:.4}) m  true error {:.1} mm  (estimated 95%: {:.1} mm horizontal, {:.1} mm vertical)  GDOP {:.2}",
                s.position_m[0], s.position_m[1], s.position_m[2], err * 1000.0,
                s.error.horizontal_95_m * 1000.0, s.error.vertical_95_m * 1000.0, s.dop.gdop
            );
            println!(
                "clock bias: {:.6} s (true transmission start {:.6} s)",
                s.clock_bias_m / config.sound_speed_m_s,
                truth.transmission_start_s
            );
        }
        Verdict::NoSignal(why) => println!("no fix: {why}"),
        Verdict::Rejected { reason, .. } => println!("no fix: {reason}"),
    }
    println!("{}", FixRecord::new(&outcome, None, 0).to_json_line());
    Ok(())
}

/// Renders the man pages from the command tree this binary was built with (its features decide
/// which commands there are), one file per command.
fn write_man_pages(out: &Path) -> anyhow::Result<()> {
    use clap::CommandFactory;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    clap_mangen::generate_to(Cli::command(), out)
        .with_context(|| format!("cannot write the man pages into {}", out.display()))
}

#[cfg(test)]
mod tests {
    use std::any::TypeId;

    use clap::CommandFactory;

    /// Value types a user may write with a leading minus.
    fn is_signed(id: clap::builder::ValueParser) -> bool {
        let id = id.type_id();
        [
            TypeId::of::<f64>(),
            TypeId::of::<i64>(),
            TypeId::of::<i32>(),
            TypeId::of::<[f64; 3]>(),
            TypeId::of::<fishloc::core::solution::PreviousFix>(),
        ]
        .iter()
        .any(|t| id == *t)
    }

    /// Every `<subcommand> --option` taking a signed number, walked from clap's command tree.
    fn signed_options() -> Vec<(String, String, bool)> {
        let cli = super::Cli::command();
        let mut found = Vec::new();
        for command in cli.get_subcommands() {
            for arg in command.get_arguments() {
                if let Some(long) = arg.get_long().filter(|_| is_signed(arg.get_value_parser().clone())) {
                    let allowed = arg.is_allow_hyphen_values_set() || arg.is_allow_negative_numbers_set();
                    found.push((command.get_name().to_string(), long.to_string(), allowed));
                }
            }
        }
        found
    }

    #[test]
    fn every_option_taking_a_signed_number_accepts_a_leading_minus() {
        let options = signed_options();
        // The walk sees the options the issue named (so it walks the real tree).
        for (command, long) in [("locate", "drift-ppm"), ("simulate", "snr-db"), ("eval", "snr-db")] {
            assert!(
                options.iter().any(|(c, l, _)| c == command && l == long),
                "{command} --{long} not found among {options:?}"
            );
        }
        let refused: Vec<_> = options.iter().filter(|(_, _, allowed)| !allowed).collect();
        assert!(
            refused.is_empty(),
            "these refuse `-20` (add allow_hyphen_values, and a row in tests/signed_numbers.rs): {refused:?}"
        );
    }

    /// tests/signed_numbers.rs passes a negative value to each of these through the binary.
    #[test]
    fn the_binary_test_covers_every_signed_option() {
        // Compared without whitespace: rustfmt may break a row over lines.
        let covered: String = include_str!("../../../tests/signed_numbers.rs")
            .split_whitespace()
            .collect();
        for (command, long, _) in signed_options() {
            let row = format!("(\"{command}\",\"--{long}\"");
            assert!(covered.contains(&row), "tests/signed_numbers.rs has no row {row}...)");
        }
    }

    #[test]
    fn a_panic_reaches_the_journal_at_crit_on_every_line() {
        let lines = super::journal_panic_lines("panicked at src/x.rs:1:2:\nboom", Some("0: main\n1: start\n".into()));
        assert_eq!(
            lines,
            "<2>panic: panicked at src/x.rs:1:2:\n<2>boom\n<2>0: main\n<2>1: start\n"
        );
        assert_eq!(super::journal_panic_lines("boom", None), "<2>panic: boom\n");
    }

    #[test]
    fn the_error_line_holds_every_context_and_cause_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let config = fishloc::config::ConfigError::Io {
            path: "fish.toml".into(),
            cause: io,
        };
        let error = anyhow::Error::new(config).context("run");
        assert_eq!(format!("{error:#}"), "run: cannot read config fish.toml: no such file");
    }
}
