//! The `transmit`, `gdop` and `plot` subcommands of the `fishloc` binary (thin wrappers over
//! [`fishloc::tools::transmit`], [`fishloc::tools::planner`] and [`fishloc::tools::plot`]).

use std::path::Path;

use anyhow::Context;

use fishloc::config::Config;
use fishloc::core::solution::SolverSettings;
use fishloc::tools::planner;
use fishloc::tools::transmit::{self, CommandSchedule, CommandSource, Scheduled};

/// Candidate spacing (m) of `gdop --suggest`, and the coarsest evaluation grid it uses.
const SUGGEST_CANDIDATE_SPACING_M: f64 = 0.6;
const SUGGEST_MIN_RESOLUTION_M: f64 = 0.3;

pub fn transmit(
    config: &Config,
    write: Option<&Path>,
    play: bool,
    command: Option<&str>,
    commands: Option<&Path>,
    cycles: Option<u64>,
) -> anyhow::Result<()> {
    let order = command
        .map(|text| transmit::parse_order(text, config))
        .transpose()?
        .flatten();
    let source = match (order, commands) {
        (Some(order), _) => CommandSource::Every(order),
        (None, Some(path)) => CommandSource::Schedule(CommandSchedule::load(path, config)?),
        (None, None) => CommandSource::Nothing,
    };
    if let Some(path) = write {
        // A single-chirp command writes its chirp alone, as before bursts (a transmitter file
        // built for single chirps stays one); a burst order writes what period 0 plays.
        let extras = match order {
            Some(Scheduled::Chirp(c)) => vec![transmit::command_chirp(config, c)],
            Some(burst) => transmit::extras_for(config, burst, 0),
            None => Vec::new(),
        };
        let file = transmit::build(config, &extras).context("cannot build the transmitter file")?;
        file.write_wav(path)?;
        eprintln!(
            "wrote {}: {} channels, {} frames at {} Hz",
            path.display(),
            file.channels,
            file.frames(),
            file.sample_rate
        );
    }
    if play {
        return play_transmitter(config, &source, cycles);
    }
    Ok(())
}

#[cfg(feature = "alsa")]
fn play_transmitter(config: &Config, source: &CommandSource, cycles: Option<u64>) -> anyhow::Result<()> {
    Ok(fishloc::tools::transmit::playback::run_transmitter(
        config, source, cycles,
    )?)
}

#[cfg(not(feature = "alsa"))]
fn play_transmitter(_config: &Config, _source: &CommandSource, _cycles: Option<u64>) -> anyhow::Result<()> {
    anyhow::bail!("`transmit --play` needs audio output: build with `cargo build --release --features alsa`")
}

/// Without the `tools` feature (the robot's build) nothing plots: the PNG options, hidden from
/// `--help` there, refuse by name before any work instead of being unknown arguments.
pub fn refuse_png_without_tools(option: &str, given: bool) -> anyhow::Result<()> {
    if given && !cfg!(feature = "tools") {
        anyhow::bail!("`{option}` draws a PNG, which needs the `tools` feature; this fishloc was built without it");
    }
    Ok(())
}

#[cfg(feature = "tools")]
use indicatif::ProgressBar;

/// The robot's build has no progress bars (no indicatif): this one shows nothing.
#[cfg(not(feature = "tools"))]
struct ProgressBar;

#[cfg(not(feature = "tools"))]
impl ProgressBar {
    fn set_position(&self, _done: u64) {}
    fn finish_and_clear(&self) {}
}

#[cfg(feature = "tools")]
fn progress_bar(len: usize, what: &str) -> ProgressBar {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({eta})") {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(what.to_string());
    bar
}

#[cfg(not(feature = "tools"))]
fn progress_bar(_len: usize, _what: &str) -> ProgressBar {
    ProgressBar
}

pub fn gdop(
    config: &Config,
    resolution_m: f64,
    start_m: [f64; 3],
    csv: Option<&Path>,
    png: Option<&Path>,
    suggest: bool,
) -> anyhow::Result<()> {
    refuse_png_without_tools("gdop --png", png.is_some())?;
    let settings = SolverSettings::new(&config.setup());
    let sigmas: Vec<f64> = config.speakers.iter().map(|s| s.sigma_m).collect();
    let grid = planner::grid(&config.tank, resolution_m)?;
    let bar = progress_bar(grid.len(), "cells");
    let analysis = planner::analyse(&settings, &sigmas, &grid, resolution_m, start_m, &mut |n| {
        bar.set_position(n as u64)
    })?;
    bar.finish_and_clear();
    print!("{}", planner::format_summary(&analysis));
    if let Some(path) = csv {
        planner::write_csv(&analysis, path)?;
    }
    #[cfg(feature = "tools")]
    if let Some(path) = png {
        planner::write_png(&analysis, &config.tank, path)?;
    }
    if suggest {
        let coarse = resolution_m.max(SUGGEST_MIN_RESOLUTION_M);
        let coarse_grid = planner::grid(&config.tank, coarse)?;
        let moves = planner::suggest_moves(&config.tank, config.speakers.len(), SUGGEST_CANDIDATE_SPACING_M)?;
        let bar = progress_bar(moves, "moves");
        let best = planner::suggest(
            &settings,
            &sigmas,
            &coarse_grid,
            SUGGEST_CANDIDATE_SPACING_M,
            &mut |n| bar.set_position(n as u64),
        )?;
        bar.finish_and_clear();
        match best {
            None => println!(
                "suggest (by fishloc's solver's unique-fix volume): no single move of a speaker (candidates \
                 {SUGGEST_CANDIDATE_SPACING_M} m apart) enlarges it"
            ),
            Some(s) => {
                let mut moved = settings.clone();
                moved.speakers[s.speaker] = s.to_m;
                let full = planner::analyse(&moved, &sigmas, &grid, resolution_m, start_m, &mut |_| {})?;
                let [fx, fy, fz] = s.from_m;
                let [tx, ty, tz] = s.to_m;
                println!(
                    "suggest (by fishloc's solver's unique-fix volume): move {} from ({fx:.2}, {fy:.2}, {fz:.2}) to \
                     ({tx:.2}, {ty:.2}, {tz:.2}) m: unique fix {:.2} % -> {:.2} % (at {coarse} m), {:.2} % -> {:.2} % \
                     (at {resolution_m} m), mean GDOP there {:.2}; ambiguous {:.2} % -> {:.2} %; the paper's usable \
                     volume {:.1} % -> {:.1} %",
                    config.speakers[s.speaker].name,
                    100.0 * s.unique_before,
                    100.0 * s.unique_after,
                    100.0 * analysis.summary.own.unique,
                    100.0 * full.summary.own.unique,
                    full.summary.own.mean_gdop_unique,
                    100.0 * analysis.summary.own.ambiguous,
                    100.0 * full.summary.own.ambiguous,
                    100.0 * analysis.summary.usable,
                    100.0 * full.summary.usable,
                );
            }
        }
    }
    Ok(())
}

/// `fishloc plot`: a WAV recording (told by its RIFF header) or a results log.
#[cfg(feature = "tools")]
pub fn plot(config: &Config, input: &Path, output: &Path, every: usize) -> anyhow::Result<()> {
    if !is_wav(input)? {
        let (log, tracked) = read_track(config, input)?;
        return fishloc::tools::track_plot::plot_track(config, &log, &tracked, every, output)
            .with_context(|| format!("cannot plot {}", input.display()));
    }
    plot_recording(config, input, output)
}

/// Whether `path` starts with a WAV file's RIFF (or RF64) header.
#[cfg(feature = "tools")]
fn is_wav(path: &Path) -> anyhow::Result<bool> {
    use std::io::Read;
    let mut head = Vec::with_capacity(4);
    std::fs::File::open(path)
        .and_then(|f| f.take(4).read_to_end(&mut head))
        .with_context(|| format!("cannot read {}", path.display()))?;
    Ok(head == b"RIFF" || head == b"RF64")
}

/// Reads the results log at `path` (a progress bar on a terminal) and runs the filter and the
/// smoother over it.
fn read_track(
    config: &Config,
    path: &Path,
) -> anyhow::Result<(
    fishloc::io::results_log::ResultsLog,
    Vec<fishloc::tools::track::TrackedCycle>,
)> {
    let setup = config.setup();
    let bytes = std::fs::metadata(path).map_or(0, |m| m.len() as usize);
    let bar = progress_bar(bytes, "reading the results log");
    let log = fishloc::io::results_log::read(path, &setup, &mut |done, _| bar.set_position(done as u64))
        .with_context(|| format!("cannot read the results log {}", path.display()))?;
    bar.finish_and_clear();
    let tracked =
        fishloc::tools::track::track(&log, &setup).with_context(|| format!("cannot track {}", path.display()))?;
    Ok((log, tracked))
}

/// `fishloc smooth`: the smoothed track of a results log as JSON lines.
pub fn smooth(config: &Config, log_path: &Path, output: Option<&Path>) -> anyhow::Result<()> {
    use std::io::Write;
    let (log, tracked) = read_track(config, log_path)?;
    let mut text = String::new();
    for line in fishloc::tools::track::smoothed_records(&log, &tracked) {
        text.push_str(&line);
        text.push('\n');
    }
    match output {
        Some(path) => std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?,
        None => std::io::stdout()
            .write_all(text.as_bytes())
            .context("cannot write to stdout")?,
    }
    Ok(())
}

#[cfg(feature = "tools")]
fn plot_recording(config: &Config, recording: &Path, output: &Path) -> anyhow::Result<()> {
    let mut samples = Vec::new();
    let capture = fishloc::io::wav::RecordingReader::default().read(recording, config, &mut samples)?;
    let mut locator = fishloc::core::pipeline::Locator::new(&config.setup());
    let hints = fishloc::core::arrivals::LocateHints::from_setup(&config.setup());
    // As `locate` does, so that the plot shows its decision (a clipped chirp included).
    let outcome = locator.locate_capture(&samples, &capture, &hints);
    fishloc::tools::plot::plot_recording(config, &samples, &outcome, &hints, output)
        .with_context(|| format!("cannot plot {}", recording.display()))?;
    println!(
        "{}: {}",
        output.display(),
        fishloc::tools::plot::describe_verdict(&outcome)
    );
    Ok(())
}

/// Where `locate --plot DIR` draws the plot of `recording`.
#[cfg(feature = "tools")]
pub fn plot_path(dir: &Path, recording: &Path) -> std::path::PathBuf {
    let stem = recording
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy());
    dir.join(format!("{stem}.png"))
}
