//! Plots of a recording: what the receiver heard and where it put each first arrival.
//!
//! Input: the recording (mono samples, DC removed), the configuration and the pipeline's
//! [`Outcome`] for it.
//! Output: a PNG like the paper's Fig. 4: on top, the matched-filter envelope over the whole
//! window normalised to its peak, the detection threshold, and each speaker's detected direct
//! arrival; below, one inset per speaker with the full-rate envelope around its chirp (direct
//! path and reflections), the threshold and the arrival. Text uses DejaVu Sans embedded in the
//! binary (no system fonts).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::config::Config;
use crate::pipeline::Outcome;
use crate::signal::chirp::Chirp;
use crate::signal::matched_filter::MatchedFilter;

/// Rms / median of a Rayleigh-distributed envelope: the noise estimate the arrivals stage uses.
const RAYLEIGH_RMS_PER_MEDIAN: f32 = 1.201_122_4;
/// Full-rate samples shown before and after each arrival in the insets.
const INSET_BEFORE: i64 = 60;
const INSET_AFTER: i64 = 100;
const WIDTH_PX: u32 = 1200;
const TOP_PX: u32 = 360;
const INSET_PX: u32 = 280;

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
    (WIDTH_PX, TOP_PX + INSET_PX)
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

/// Draws the recording's matched-filter output and detected arrivals to `path` (PNG).
pub fn plot_recording(config: &Config, samples: &[f32], outcome: &Outcome, path: &Path) -> Result<(), PlotError> {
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
    let chirp = Chirp::localization(config);
    let mut filter = MatchedFilter::new(&chirp, samples.len());
    filter.coarse(samples);
    let envelope = filter.envelope();
    let decimation = filter.decimation() as f64;
    let peak = envelope.iter().fold(0.0f32, |m, &v| m.max(v)).max(f32::MIN_POSITIVE);
    let mut sorted = envelope.to_vec();
    let mid = sorted.len() / 2;
    let coarse_noise = *sorted.select_nth_unstable_by(mid, f32::total_cmp).1 * RAYLEIGH_RMS_PER_MEDIAN;
    let threshold_ratio = 10f64.powf(config.detection.threshold_db / 20.0);
    let coarse_threshold = f64::from(coarse_noise) * threshold_ratio / f64::from(peak);

    let root = BitMapBackend::new(path, recording_png_size()).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (top, bottom) = root.split_vertically(TOP_PX);
    let duration_s = samples.len() as f64 / fs;
    let title = match (&outcome.solution, outcome.reason.as_deref()) {
        (Some(s), None) => format!(
            "fix ({:.3}, {:.3}, {:.3}) m, GDOP {:.2}",
            s.position_m[0], s.position_m[1], s.position_m[2], s.dop.gdop
        ),
        (_, reason) => format!("{:?}: {}", outcome.status, reason.unwrap_or("")),
    };
    let mut chart = ChartBuilder::on(&top)
        .caption(format!("Matched-filter output -- {title}"), ("sans-serif", 18))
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
    let mut fine = vec![num_complex::Complex32::new(0.0, 0.0); (INSET_BEFORE + INSET_AFTER + 1) as usize];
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
        filter.fine(samples, first_lag, &mut fine);
        let fine_peak = fine.iter().fold(0.0f32, |m, v| m.max(v.norm())).max(f32::MIN_POSITIVE);
        let mut inset = ChartBuilder::on(area)
            .caption(
                format!(
                    "{} ({:.1} dB, {} paths)",
                    speaker.name,
                    speaker.snr_db,
                    speaker.paths.unwrap_or(0)
                ),
                ("sans-serif", 14),
            )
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
                    .map(|(k, v)| ((first_lag + k as i64) as f64 - arrival, f64::from(v.norm() / fine_peak))),
                BLACK.stroke_width(1),
            ))
            .map_err(e)?;
        let level = fine_threshold / f64::from(fine_peak);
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
    root.present().map_err(e)?;
    Ok(())
}
