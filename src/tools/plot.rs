//! Plots of a recording: what the receiver heard and where it put each first arrival.
//!
//! Input: the recording (mono samples, DC removed), the configuration, the hints it was located
//! with and the pipeline's [`Outcome`] for it.
//! Output: a PNG like the paper's Fig. 4: on top, the matched-filter envelope over the whole
//! window normalised to its peak, the detection threshold, what the sequence search made of it
//! (the first stage run again: each speaker's slot under the chosen alignment, shaded; the peak
//! each slot took; chirp-shaped peaks no slot took; peaks above the threshold refused as not
//! shaped like a chirp), and each speaker's detected direct arrival, under a title (wrapped, a
//! rejection's reason can be long) with the verdict: the fix,
//! its 95 % error and whether anything verified it, or the reason; below, one inset per speaker
//! with the full-rate envelope around its chirp (direct path and reflections), the threshold and
//! the arrival, captioned with what the locator decided about it (SNR, paths, how the arrival was
//! timed, why a refit was refused, samples clipped, its sigma and residual, whether the fix used
//! it); at the bottom, the command bank as
//! [`CommandBank::hear`] hears it (the daemon and `locate` obey nothing else): each command
//! filter's envelope over its search segment from the fix's transmission start, in dB above that
//! filter's noise floor, the command threshold, when the command was due, and the decision; without
//! a fix no filter output at all, only a caption saying no command was heard, so that a plot never
//! shows a command the robot would not obey. Text uses DejaVu Sans embedded in the binary (no
//! system fonts).
//!
//! Only with the `tools` feature: the robot never plots, so its build carries neither plotters
//! nor the font.

#![cfg(feature = "tools")]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::config::Config;
use crate::core::arrivals::{ArrivalDetector, LocateHints, SequenceSearch};
use crate::core::command::{CommandBank, CommandDecision, CommandHearing, CommandTrace};
use crate::core::pipeline::{Outcome, SpeakerObservation};
use crate::core::signal::chirp::Chirp;
use crate::core::signal::matched_filter::MatchedFilter;
use crate::core::solution::Mode;

/// Rms / median of a Rayleigh-distributed envelope: the noise estimate the arrivals stage uses.
const RAYLEIGH_RMS_PER_MEDIAN: f32 = 1.201_122_4;
/// Full-rate samples shown before and after each arrival in the insets.
const INSET_BEFORE: i64 = 60;
const INSET_AFTER: i64 = 100;
const WIDTH_PX: u32 = 1200;
const TOP_PX: u32 = 360;
/// The title's lines at most, at its font size: a rejection's reason can be long.
const TITLE_LINES: usize = 3;
const TITLE_FONT_PX: u32 = 18;
/// The insets' captions: two lines at this size.
const INSET_FONT_PX: u32 = 13;
const INSET_PX: u32 = 280;
const COMMAND_PX: u32 = 260;
/// Lowest level (dB over the noise floor) the command panel shows.
const COMMAND_FLOOR_DB: f64 = -20.0;

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("the embedded font cannot be loaded: {0}")]
    Font(String),
    #[error("recording is empty")]
    Empty,
    #[error("{path}: cannot draw: {reason}")]
    Draw { path: PathBuf, reason: String },
}

/// Registers the embedded DejaVu Sans as plotters' "sans-serif" (once per process).
pub fn register_font() -> Result<(), String> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
                .map_err(|_| "DejaVu Sans is not a valid font".to_string())
        })
        .clone()
}

/// Pixel size of the PNG [`plot_recording`] draws.
pub fn recording_png_size() -> (u32, u32) {
    (WIDTH_PX, TOP_PX + INSET_PX + COMMAND_PX)
}

/// One colour per speaker.
fn speaker_colour(i: usize) -> RGBColor {
    const COLOURS: [RGBColor; 6] = [
        RGBColor(214, 39, 40),
        RGBColor(31, 119, 180),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(23, 190, 207),
    ];
    COLOURS[i % COLOURS.len()]
}

/// Draws the recording's matched-filter output and detected arrivals to `path` (PNG), as the
/// locator saw them with `hints` and decided in `outcome`; returns what its command panel shows.
pub fn plot_recording(
    config: &Config,
    samples: &[f32],
    outcome: &Outcome,
    hints: &LocateHints,
    path: &Path,
) -> Result<CommandPanel, PlotError> {
    if samples.is_empty() {
        return Err(PlotError::Empty);
    }
    register_font().map_err(PlotError::Font)?;
    let draw_err = |reason: String| PlotError::Draw {
        path: path.into(),
        reason,
    };
    let e = |err: DrawingAreaErrorKind<_>| draw_err(err.to_string());
    let fs = config.fs();
    let setup = config.setup();
    let chirp = Chirp::localization(&setup);
    let mut filter = MatchedFilter::new(&chirp, samples.len());
    // The locator's own first stage, run again: what it made of the sequence.
    let mut detector = ArrivalDetector::new(&setup, &filter);
    if detector.detect(&mut filter, samples, hints).is_err() {
        // No chirp-shaped peak (or too short, silent): the envelope is still worth a look.
        filter.coarse(samples);
    }
    let search = detector.sequence_search();
    let envelope = filter.envelope();
    let decimation = filter.decimation() as f64;
    let coarse_time_s = |m: f64| m * decimation / fs;
    let peak = envelope.iter().fold(0.0f32, |m, &v| m.max(v)).max(f32::MIN_POSITIVE);
    let mut sorted = envelope.to_vec();
    let mid = sorted.len() / 2;
    let coarse_noise = *sorted.select_nth_unstable_by(mid, f32::total_cmp).1 * RAYLEIGH_RMS_PER_MEDIAN;
    let threshold_ratio = 10f64.powf(config.detection.threshold_db / 20.0);
    let coarse_threshold = if search.threshold.is_finite() {
        f64::from(search.threshold / peak)
    } else {
        f64::from(coarse_noise) * threshold_ratio / f64::from(peak)
    };

    let root = BitMapBackend::new(path, recording_png_size()).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (top, rest) = root.split_vertically(TOP_PX);
    let (bottom, command_area) = rest.split_vertically(INSET_PX);
    let duration_s = samples.len() as f64 / fs;
    let title = format!("Matched-filter output -- {}", describe_verdict(outcome));
    let top = caption_above(&top, &title, TITLE_FONT_PX, TITLE_LINES, 20).map_err(e)?;
    let mut chart = ChartBuilder::on(&top)
        .margin(10)
        .x_label_area_size(32)
        .y_label_area_size(48)
        .build_cartesian_2d(0.0..duration_s, 0.0..1.05)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("time in recording (s)")
        .y_desc("normalised output")
        .light_line_style(WHITE)
        .draw()
        .map_err(e)?;
    // The winning alignment's slots, shaded under everything else.
    for (i, slot) in search.slots.iter().enumerate() {
        let span = (coarse_time_s(slot.first as f64), coarse_time_s(slot.last as f64));
        let slot = chart
            .draw_series([Rectangle::new(
                [(span.0, 0.0), (span.1, 1.05)],
                speaker_colour(i).mix(0.3).filled(),
            )])
            .map_err(e)?;
        if i == 0 {
            slot.label("each speaker's slot in the chosen alignment")
                .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], speaker_colour(0).mix(0.25).filled()));
        }
    }
    // Arrival markers first, so the envelope's peaks stay visible on top of them.
    for (i, speaker) in outcome.speakers.iter().enumerate() {
        let Some(arrival) = speaker.arrival_sample else {
            continue;
        };
        let t = arrival / fs;
        let colour = speaker_colour(i);
        chart
            .draw_series(LineSeries::new([(t, 0.0), (t, 1.05)], colour.mix(0.55).stroke_width(3)))
            .map_err(e)?
            .label(format!("{} first arrival {:.4} s", speaker.name, t))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
    }
    chart
        .draw_series(LineSeries::new(
            envelope
                .iter()
                .enumerate()
                .map(|(m, &v)| (m as f64 * decimation / fs, f64::from(v / peak))),
            BLACK.stroke_width(1),
        ))
        .map_err(e)?;
    chart
        .draw_series(LineSeries::new(
            [(0.0, coarse_threshold), (duration_s, coarse_threshold)],
            RGBColor(120, 120, 120).stroke_width(1),
        ))
        .map_err(e)?
        .label(format!(
            "detection threshold ({} dB above noise)",
            config.detection.threshold_db
        ))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RGBColor(120, 120, 120)));
    let reach = filter.template_len().div_ceil(filter.decimation());
    draw_candidates(&mut chart, envelope, &search, peak, reach, &coarse_time_s).map_err(e)?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(e)?;

    // Insets: the full-rate envelope around each heard speaker's direct arrival.
    let fine_threshold = f64::from(filter.fine_noise_from_coarse(coarse_noise)) * threshold_ratio;
    let insets = bottom.split_evenly((1, outcome.speakers.len().max(1)));
    let mut block = filter.arrival_block((INSET_BEFORE + INSET_AFTER + 1) as usize);
    for (i, (area, speaker)) in insets.iter().zip(&outcome.speakers).enumerate() {
        let colour = speaker_colour(i);
        let Some(arrival) = speaker.arrival_sample else {
            area.draw(&Text::new(
                format!("{}: not heard (best {:.1} dB)", speaker.name, speaker.snr_db),
                (20, 40),
                ("sans-serif", 15),
            ))
            .map_err(e)?;
            continue;
        };
        let first_lag = arrival.floor() as i64 - INSET_BEFORE;
        block.compute(samples, first_lag);
        let fine = block.values();
        let fine_peak = fine.iter().fold(0.0f64, |m, v| m.max(v.norm())).max(f64::MIN_POSITIVE);
        let area = caption_above(area, &describe_speaker(speaker), INSET_FONT_PX, 2, 8).map_err(e)?;
        let mut inset = ChartBuilder::on(&area)
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(36)
            .build_cartesian_2d(-INSET_BEFORE as f64..INSET_AFTER as f64, 0.0..1.05)
            .map_err(e)?;
        inset
            .configure_mesh()
            .x_desc("samples from arrival")
            .light_line_style(WHITE)
            .x_labels(5)
            .y_labels(5)
            .x_label_formatter(&|v| format!("{v:.0}"))
            .label_style(("sans-serif", 11))
            .draw()
            .map_err(e)?;
        inset
            .draw_series(LineSeries::new(
                fine.iter()
                    .enumerate()
                    .map(|(k, v)| ((first_lag + k as i64) as f64 - arrival, v.norm() / fine_peak)),
                BLACK.stroke_width(1),
            ))
            .map_err(e)?;
        let level = fine_threshold / fine_peak;
        inset
            .draw_series(LineSeries::new(
                [(-INSET_BEFORE as f64, level), (INSET_AFTER as f64, level)],
                RGBColor(120, 120, 120),
            ))
            .map_err(e)?;
        inset
            .draw_series(LineSeries::new([(0.0, 0.0), (0.0, 1.05)], colour.stroke_width(2)))
            .map_err(e)?;
    }
    let panel = CommandPanel::new(config, samples, outcome);
    draw_command_panel(config, &panel, &command_area).map_err(e)?;
    root.present().map_err(e)?;
    Ok(panel)
}

/// The peaks the sequence search weighed, on the top chart: each one a slot took (a dot in its
/// speaker's colour), chirp-shaped ones no slot took (a ring), and those above the threshold
/// refused as not shaped like a chirp (a cross: a click, a step, an onset, a burst of noise;
/// those within `reach` coarse samples of a chirp-shaped peak are its side lobes, not drawn).
fn draw_candidates<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    envelope: &[f32],
    search: &SequenceSearch<'_>,
    peak: f32,
    reach: usize,
    coarse_time_s: &dyn Fn(f64) -> f64,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let at = |i: usize, v: f32| (coarse_time_s(i as f64), f64::from(v / peak));
    let taken = |i: usize| search.slots.iter().position(|s| s.taken.is_some_and(|p| p.0 == i));
    let chirp_shaped = |i: usize| search.chirp_shaped.binary_search_by_key(&i, |p| p.0).is_ok();
    let n = envelope.len();
    let refused: Vec<(f64, f64)> = (0..n)
        .filter(|&i| {
            let v = envelope[i];
            v >= search.threshold
                && (i == 0 || envelope[i - 1] <= v)
                && (i + 1 == n || envelope[i + 1] < v)
                && !chirp_shaped(i)
                // Within a template's length of a chirp: its side lobes and reflections.
                && !search.chirp_shaped.iter().any(|p| p.0.abs_diff(i) <= reach)
        })
        .map(|i| at(i, envelope[i]))
        .collect();
    let grey = RGBColor(90, 90, 90);
    if !refused.is_empty() {
        chart
            .draw_series(refused.iter().map(|&p| Cross::new(p, 4, grey.stroke_width(1))))?
            .label("above the threshold, refused: not shaped like a chirp")
            .legend(move |(x, y)| Cross::new((x + 10, y), 4, grey.stroke_width(1)));
    }
    let untaken: Vec<(f64, f64)> = search
        .chirp_shaped
        .iter()
        .filter(|p| taken(p.0).is_none())
        .map(|&(i, v)| at(i, v))
        .collect();
    if !untaken.is_empty() {
        chart
            .draw_series(untaken.iter().map(|&p| Circle::new(p, 4, grey.stroke_width(1))))?
            .label("chirp-shaped, taken by no slot (not the slot's strongest, or outside every slot)")
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, grey.stroke_width(1)));
    }
    chart.draw_series(
        search
            .chirp_shaped
            .iter()
            .filter_map(|&(i, v)| taken(i).map(|k| Circle::new(at(i, v), 4, speaker_colour(k).filled()))),
    )?;
    Ok(())
}

/// What the locator made of the recording: the fix with its 95 % error and whether anything
/// verified it, or the status and the reason: the plot's title, and what `fishloc plot` prints.
pub fn describe_verdict(outcome: &Outcome) -> String {
    match outcome.verdict.fix() {
        Some(s) => format!(
            "fix ({:.3}, {:.3}, {:.3}) m, 95 % {:.3} m across / {:.3} m deep, GDOP {:.2}, {}",
            s.position_m[0],
            s.position_m[1],
            s.position_m[2],
            s.error.horizontal_95_m,
            s.error.vertical_95_m,
            s.dop.gdop,
            match (&s.residual_test, s.mode) {
                (Some(_), _) if s.verified() => "residual test passed",
                (Some(t), Mode::DepthAided) if t.passed => {
                    "depth-aided, unverified (residual test passed, but too few speakers to check the depth)"
                }
                (Some(_), _) => "residual test failed",
                (None, Mode::Pseudorange) => "unverified (4 speakers: no redundancy)",
                (None, Mode::DepthAided) => "depth-aided, unverified (3 speakers and the depth: no redundancy)",
            }
        ),
        None => format!(
            "{:?}: {}",
            outcome.verdict.status(),
            outcome.verdict.reason().map(|r| r.to_string()).unwrap_or_default()
        ),
    }
}

/// An inset's caption: what the locator decided about this speaker's chirp.
fn describe_speaker(speaker: &SpeakerObservation) -> String {
    let mut parts = vec![
        format!("{:.1} dB", speaker.snr_db),
        format!("{} paths", speaker.paths.unwrap_or(0)),
    ];
    if let Some(timing) = speaker.timing {
        parts.push(timing.code().replace('_', " "));
    }
    if let Some(refusal) = speaker.refit_refusal {
        parts.push(format!("refit refused ({})", refusal.code().replace('_', " ")));
    }
    if speaker.clipped_samples > 0 {
        parts.push(format!("{} samples clipped", speaker.clipped_samples));
    }
    if let Some(sigma) = speaker.sigma_m {
        parts.push(format!("sigma {sigma:.2} m"));
    }
    if let Some(residual) = speaker.residual_m {
        parts.push(format!("residual {residual:+.3} m"));
    }
    parts.push(if speaker.used { "used" } else { "not used" }.into());
    format!("{}: {}", speaker.name, parts.join(", "))
}

/// Writes `text` wrapped into at most `lines` lines of `font_px` type across the top of `area`,
/// `left_px` in from either side; returns the area below it.
fn caption_above<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    text: &str,
    font_px: u32,
    lines: usize,
    left_px: u32,
) -> Result<DrawingArea<DB, plotters::coord::Shift>, DrawingAreaErrorKind<DB::ErrorType>> {
    let line_px = font_px + font_px / 4;
    let (caption, rest) = area.split_vertically(lines as u32 * line_px + 8);
    // DejaVu Sans averages about 0.55 em per character.
    let chars = caption.dim_in_pixel().0.saturating_sub(2 * left_px) as usize * 100 / (55 * font_px as usize);
    for (k, line) in wrap(text, chars, lines).iter().enumerate() {
        caption.draw(&Text::new(
            line.as_str(),
            (left_px as i32, 4 + (k as u32 * line_px) as i32),
            ("sans-serif", font_px),
        ))?;
    }
    Ok(rest)
}

/// `text` broken at spaces into lines of at most `width` characters (a longer word stands
/// alone), at most `max_lines` of them: the last one that does not fit ends in "...".
fn wrap(text: &str, width: usize, max_lines: usize) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for word in text.split_whitespace() {
        match lines.last_mut() {
            Some(line) if line.chars().count() + 1 + word.chars().count() <= width => {
                line.push(' ');
                line.push_str(word);
            }
            _ => lines.push(word.to_string()),
        }
    }
    if lines.len() > max_lines {
        lines.truncate(max_lines);
        if let Some(last) = lines.last_mut() {
            last.push_str(" ...");
        }
    }
    lines
}

/// Colour of each command's trace, in [`crate::core::command::COMMANDS`] order.
const COMMAND_COLOURS: [RGBColor; 3] = [RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44)];

/// What the command panel shows: the command bank as [`CommandBank::hear`] hears the recording.
#[derive(Debug, Clone, PartialEq)]
pub enum CommandPanel {
    /// Searched from the fix's transmission start: the decision and each filter's envelope.
    Heard {
        /// The fix's transmission start (s after the first sample).
        transmission_start_s: f64,
        decision: CommandDecision,
        traces: Box<[CommandTrace; 3]>,
    },
    /// The fix's search segment lies outside the recording: nothing to draw.
    OutsideRecording { transmission_start_s: f64 },
    /// No fix, so no command heard: no filter output drawn, since from a guessed start a
    /// reflection or another sound could pass for a command.
    NoFix,
}

impl CommandPanel {
    /// What the command bank hears in `samples`, located as `outcome`.
    pub fn new(config: &Config, samples: &[f32], outcome: &Outcome) -> CommandPanel {
        let ppm = LocateHints::from_setup(&config.setup()).sample_clock_ppm;
        let mut bank = CommandBank::new(&config.setup());
        let (Some(transmission_start_s), CommandHearing::Searched(decision)) =
            (bank.transmission_start_s(outcome), bank.hear(samples, outcome, ppm))
        else {
            return CommandPanel::NoFix;
        };
        match bank.traces(samples, transmission_start_s, ppm) {
            Some(traces) => CommandPanel::Heard {
                transmission_start_s,
                decision,
                traces: Box::new(traces),
            },
            None => CommandPanel::OutsideRecording { transmission_start_s },
        }
    }

    /// The panel's caption.
    pub fn caption(&self, config: &Config) -> String {
        match self {
            CommandPanel::Heard { decision, .. } => {
                format!("Command bank -- {}", describe_decision(config, decision))
            }
            CommandPanel::OutsideRecording { transmission_start_s } => format!(
                "Command bank: the search segment (transmission start {transmission_start_s:.4} s) lies outside the recording"
            ),
            CommandPanel::NoFix => {
                "Command bank -- no fix: no command heard (a command is only trusted from a fix's transmission start)".into()
            }
        }
    }
}

/// The command panel: each filter's envelope over its search segment, in dB over that filter's
/// noise floor, with the threshold, the due time and the decision; otherwise only the caption.
fn draw_command_panel<DB: DrawingBackend>(
    config: &Config,
    panel: &CommandPanel,
    area: &DrawingArea<DB, plotters::coord::Shift>,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let CommandPanel::Heard {
        transmission_start_s: start_s,
        decision,
        traces,
    } = panel
    else {
        caption_above(area, &panel.caption(config), 15, 2, 20)?;
        return Ok(());
    };
    let (start_s, traces) = (*start_s, traces.as_ref());
    let fs = config.fs();
    let level_db = |trace: &CommandTrace, v: f32| match trace.noise {
        Some(noise) => (20.0 * (f64::from(v) / noise).log10()).max(COMMAND_FLOOR_DB),
        None => COMMAND_FLOOR_DB,
    };
    let time_s = |trace: &CommandTrace, m: usize| (trace.first_sample + m * trace.step_samples) as f64 / fs;
    let t0 = time_s(&traces[0], 0);
    let t1 = traces
        .iter()
        .map(|t| time_s(t, t.envelope.len().saturating_sub(1)))
        .fold(t0 + 1.0 / fs, f64::max);
    let top_db = decision
        .snr_db
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(config.commands.threshold_db, f64::max)
        + 6.0;
    let mut chart = ChartBuilder::on(area)
        .caption(panel.caption(config), ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(32)
        .y_label_area_size(48)
        .build_cartesian_2d(t0..t1, COMMAND_FLOOR_DB..top_db)?;
    chart
        .configure_mesh()
        .x_desc("time in recording (s)")
        .y_desc("dB over noise floor")
        .light_line_style(WHITE)
        .draw()?;
    let due_s = start_s + config.commands.at_s;
    chart
        .draw_series(LineSeries::new(
            [(due_s, COMMAND_FLOOR_DB), (due_s, top_db)],
            RGBColor(200, 160, 0).stroke_width(2),
        ))?
        .label(format!("command due ({due_s:.4} s)"))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RGBColor(200, 160, 0).stroke_width(2)));
    for ((trace, colour), &snr_db) in traces.iter().zip(COMMAND_COLOURS).zip(&decision.snr_db) {
        chart
            .draw_series(LineSeries::new(
                trace
                    .envelope
                    .iter()
                    .enumerate()
                    .map(|(m, &v)| (time_s(trace, m), level_db(trace, v))),
                colour.stroke_width(1),
            ))?
            .label(format!("{} ({snr_db:.1} dB)", command_name(trace.command)))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
    }
    let threshold_db = config.commands.threshold_db;
    chart
        .draw_series(LineSeries::new(
            [(t0, threshold_db), (t1, threshold_db)],
            RGBColor(120, 120, 120).stroke_width(1),
        ))?
        .label(format!("command threshold ({threshold_db} dB)"))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RGBColor(120, 120, 120)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
}

fn command_name(command: crate::core::protocol::FinCommand) -> String {
    format!("{command:?}").to_lowercase()
}

/// The decision in words, with the numbers it was taken on.
fn describe_decision(config: &Config, decision: &CommandDecision) -> String {
    match decision.detected {
        Some(d) => format!(
            "detected {} ({:.1} dB, {:.1} dB above the runner-up)",
            command_name(d.command),
            d.snr_db,
            d.margin_db
        ),
        None => format!(
            "no command (needs {} dB and {} dB above the runner-up)",
            config.commands.threshold_db, config.commands.margin_db
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_reason_wraps_at_spaces_within_the_width() {
        let reason = "Rejected: the residual test failed: statistic 31.4 exceeds the threshold 9.2 with 2 \
                      degrees of freedom, also with each speaker excluded in turn";
        let lines = wrap(reason, 40, 5);
        assert!(lines.len() > 1, "{lines:?}");
        assert!(lines.iter().all(|l| l.chars().count() <= 40), "{lines:?}");
        assert_eq!(
            lines.join(" ").split_whitespace().collect::<Vec<_>>(),
            reason.split_whitespace().collect::<Vec<_>>()
        );
    }

    #[test]
    fn what_does_not_fit_is_cut_with_an_ellipsis_and_a_long_word_stands_alone() {
        let lines = wrap("a b c d e f g h", 3, 2);
        assert_eq!(lines, ["a b", "c d ..."]);
        assert_eq!(
            wrap("short averyveryverylongword x", 6, 3),
            ["short", "averyveryverylongword", "x"]
        );
    }
}
