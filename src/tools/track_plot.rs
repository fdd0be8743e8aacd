//! The plot of a results log (`fishloc plot LOG`): where the fish went, in the style of the
//! paper's Fig. 6 (positions over time).
//!
//! Input: the config, the [`ResultsLog`] and its [`TrackedCycle`]s ([`crate::tools::track`]).
//! Output: a PNG ([`track_png_size`]): on the left the track in XY over the tank's outline and
//! the speakers: the logged fixes (grey dots), the filtered track (blue) and the smoothed one
//! (red), with 95 % horizontal ellipses on every `every`-th cycle of each; on the right x and y
//! against time; along the bottom z against time with the filtered and smoothed 95 % bands, the
//! floor and the surface. Search windows and cycles without a track break the lines.
//!
//! Only with the `tools` feature.

#![cfg(feature = "tools")]

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::config::Config;
use crate::core::geometry::Tank;
use crate::core::tracking::Estimate;
use crate::io::results_log::ResultsLog;
use crate::tools::plot::register_font;
use crate::tools::track::TrackedCycle;

const WIDTH_PX: u32 = 1200;
const XY_PX: u32 = 720;
const TITLE_PX: u32 = 34;
const Z_PX: u32 = 330;
/// √(χ²₂ at 0.95): a 2-D Gaussian's 95 % ellipse in sigmas.
const ELLIPSE_95: f64 = 2.447_746_830_680_816;
/// A 1-D Gaussian's 95 % half-width in sigmas.
const NORMAL_95: f64 = 1.959_963_984_540_054;
const FIX_GREY: RGBColor = RGBColor(110, 110, 110);
const FILTERED: RGBColor = RGBColor(31, 119, 180);
const SMOOTHED: RGBColor = RGBColor(214, 39, 40);

#[derive(Debug, thiserror::Error)]
pub enum TrackPlotError {
    #[error("the embedded font cannot be loaded: {0}")]
    Font(String),
    #[error("{path}: cannot draw: {reason}")]
    Draw { path: PathBuf, reason: String },
}

/// Pixel size of the PNG [`plot_track`] draws.
pub fn track_png_size() -> (u32, u32) {
    (WIDTH_PX, TITLE_PX + XY_PX + Z_PX)
}

/// Which estimate of a tracked cycle a series shows.
#[derive(Clone, Copy)]
enum Which {
    Filtered,
    Smoothed,
}

impl Which {
    fn of(self, t: &TrackedCycle) -> Option<Estimate> {
        match self {
            Which::Filtered => t.filtered,
            Which::Smoothed => t.smoothed,
        }
    }
}

/// Runs of consecutive cycles that have an estimate: (time, estimate) each.
fn runs(times: &[f64], tracked: &[TrackedCycle], which: Which) -> Vec<Vec<(f64, Estimate)>> {
    let mut out: Vec<Vec<(f64, Estimate)>> = vec![Vec::new()];
    for (t, c) in times.iter().zip(tracked) {
        match which.of(c) {
            Some(e) => out.last_mut().expect("never empty").push((*t, e)),
            None if out.last().is_some_and(|r| !r.is_empty()) => out.push(Vec::new()),
            None => {}
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

/// The 95 % ellipse of a horizontal covariance around `centre`, as a closed polyline.
fn ellipse(centre: [f64; 3], p: &[[f64; 3]; 3]) -> Vec<(f64, f64)> {
    let (a, b, c) = (p[0][0], p[0][1], p[1][1]);
    let half_sum = (a + c) / 2.0;
    let root = (((a - c) / 2.0).powi(2) + b * b).sqrt();
    let (major, minor) = ((half_sum + root).max(0.0).sqrt(), (half_sum - root).max(0.0).sqrt());
    let angle = 0.5 * (2.0 * b).atan2(a - c);
    (0..=48)
        .map(|k| {
            let t = k as f64 / 48.0 * std::f64::consts::TAU;
            let (u, v) = (ELLIPSE_95 * major * t.cos(), ELLIPSE_95 * minor * t.sin());
            (
                centre[0] + u * angle.cos() - v * angle.sin(),
                centre[1] + u * angle.sin() + v * angle.cos(),
            )
        })
        .collect()
}

/// Draws `log` with its track to `path` (PNG); `every` ≥ 1 picks the cycles with ellipses.
pub fn plot_track(
    config: &Config,
    log: &ResultsLog,
    tracked: &[TrackedCycle],
    every: usize,
    path: &Path,
) -> Result<(), TrackPlotError> {
    register_font().map_err(TrackPlotError::Font)?;
    let e = |err: DrawingAreaErrorKind<_>| TrackPlotError::Draw {
        path: path.into(),
        reason: err.to_string(),
    };
    let setup = config.setup();
    let t0 = log.cycles.first().map_or(0.0, |c| c.time_s);
    let times: Vec<f64> = log.cycles.iter().map(|c| c.time_s - t0).collect();
    let span_s = times.last().copied().unwrap_or(0.0).max(1.0);
    let every = every.max(1);

    let root = BitMapBackend::new(path, track_png_size()).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (title, rest) = root.split_vertically(TITLE_PX);
    let fixes = log.cycles.iter().filter(|c| c.fix.is_some()).count();
    let with_track = tracked.iter().filter(|t| t.filtered.is_some()).count();
    let searching = log.cycles.iter().filter(|c| c.searching).count();
    title
        .draw(&Text::new(
            format!(
                "Track: {} cycles over {:.0} s, {fixes} fixes, filtered track in {with_track} cycles, {searching} search \
                 window(s); ellipses and bands 95 %, ellipses every {every} cycle(s)",
                log.cycles.len(),
                span_s
            ),
            (14, 9),
            ("sans-serif", 17),
        ))
        .map_err(e)?;
    let (top, bottom) = rest.split_vertically(XY_PX);
    let (xy_area, right) = top.split_horizontally(XY_PX);

    // XY: tank, speakers, fixes, tracks, ellipses.
    let (half_x, half_y) = match setup.tank {
        Tank::Cylinder { radius_m, .. } => (radius_m, radius_m),
        Tank::Box { size_m, .. } => (size_m[0] / 2.0, size_m[1] / 2.0),
    };
    let half = half_x.max(half_y) * 1.08;
    let mut xy = ChartBuilder::on(&xy_area)
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(-half..half, -half..half)
        .map_err(e)?;
    xy.configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .x_label_formatter(&|v| metres(*v))
        .y_label_formatter(&|v| metres(*v))
        .light_line_style(RGBColor(238, 238, 238))
        .draw()
        .map_err(e)?;
    let outline: Vec<(f64, f64)> = match setup.tank {
        Tank::Cylinder { radius_m, .. } => (0..=180)
            .map(|k| {
                let a = k as f64 / 180.0 * std::f64::consts::TAU;
                (radius_m * a.cos(), radius_m * a.sin())
            })
            .collect(),
        Tank::Box { .. } => vec![
            (-half_x, -half_y),
            (half_x, -half_y),
            (half_x, half_y),
            (-half_x, half_y),
            (-half_x, -half_y),
        ],
    };
    xy.draw_series(LineSeries::new(outline, BLACK.stroke_width(2)))
        .map_err(e)?
        .label("tank wall")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    for speaker in &setup.speakers {
        let [x, y, z] = speaker.position_m;
        xy.draw_series([TriangleMarker::new((x, y), 9, BLACK.filled())])
            .map_err(e)?;
        let label = format!("{} (z {z:.2} m)", speaker.name);
        let offset = if y >= 0.0 { (-30, -24) } else { (-30, 12) };
        xy.draw_series([EmptyElement::at((x, y)) + Text::new(label, offset, ("sans-serif", 13))])
            .map_err(e)?;
    }
    xy.draw_series(
        log.cycles
            .iter()
            .filter_map(|c| c.fix.as_ref())
            .map(|f| Circle::new((f.position_m[0], f.position_m[1]), 1, FIX_GREY.filled())),
    )
    .map_err(e)?
    .label("logged fixes")
    .legend(|(x, y)| Circle::new((x + 10, y), 3, FIX_GREY.filled()));
    for (which, colour, name) in [
        (Which::Filtered, FILTERED, "filtered track"),
        (Which::Smoothed, SMOOTHED, "smoothed track (RTS)"),
    ] {
        let mut labelled = false;
        for run in runs(&times, tracked, which) {
            let series = xy
                .draw_series(LineSeries::new(
                    run.iter().map(|(_, e)| (e.position_m[0], e.position_m[1])),
                    colour.stroke_width(2),
                ))
                .map_err(e)?;
            if !labelled {
                series
                    .label(name)
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
                labelled = true;
            }
        }
        let ellipses = tracked
            .iter()
            .enumerate()
            .filter(|(k, _)| k % every == 0)
            .filter_map(|(_, t)| which.of(t))
            .map(|est| PathElement::new(ellipse(est.position_m, &est.position_covariance_m2), colour.mix(0.6)));
        xy.draw_series(ellipses).map_err(e)?;
    }
    xy.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(e)?;

    // x and y against time on the right, z along the bottom.
    let (x_area, y_area) = right.split_vertically(XY_PX / 2);
    let walls = [0.0, setup.tank.depth_m()];
    draw_against_time(&x_area, log, &times, tracked, 0, "x (m)", None).map_err(e)?;
    draw_against_time(&y_area, log, &times, tracked, 1, "y (m)", None).map_err(e)?;
    draw_against_time(&bottom, log, &times, tracked, 2, "z (m)", Some(walls)).map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

/// An axis label in metres, never "-0.0".
fn metres(v: f64) -> String {
    format!("{:.1}", if v.abs() < 0.05 { 0.0 } else { v })
}

/// The span of `axis` the fixes and both tracks' 95 % bands cover, at least `MIN_SPAN_M` and
/// with a margin.
fn value_range(log: &ResultsLog, tracked: &[TrackedCycle], axis: usize) -> (f64, f64) {
    const MIN_SPAN_M: f64 = 0.5;
    let fixes = log
        .cycles
        .iter()
        .filter_map(|c| c.fix.as_ref())
        .map(|f| (f.position_m[axis], 0.0));
    let tracks = tracked
        .iter()
        .flat_map(|t| [t.filtered, t.smoothed])
        .flatten()
        .map(|e| (e.position_m[axis], NORMAL_95 * e.error.sigma_m[axis]));
    let (low, high) = fixes
        .chain(tracks)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (v, band)| {
            (lo.min(v - band), hi.max(v + band))
        });
    if !(low.is_finite() && high.is_finite()) {
        return (-MIN_SPAN_M, MIN_SPAN_M);
    }
    let (centre, span) = ((low + high) / 2.0, (high - low).max(MIN_SPAN_M) * 1.1);
    (centre - span / 2.0, centre + span / 2.0)
}

/// One coordinate against time, its range fitted to the data: fixes, filtered and smoothed
/// lines with their 95 % bands; `walls` (z: floor and surface) drawn where they fall in range,
/// and the legend with them (the XY panel has its own).
fn draw_against_time<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    log: &ResultsLog,
    times: &[f64],
    tracked: &[TrackedCycle],
    axis: usize,
    label: &str,
    walls: Option<[f64; 2]>,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let span = times.last().copied().unwrap_or(0.0).max(1.0);
    let range = value_range(log, tracked, axis);
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .x_label_area_size(34)
        .y_label_area_size(48)
        .build_cartesian_2d(0.0..span, range.0..range.1)?;
    chart
        .configure_mesh()
        .x_desc("time since the first cycle (s)")
        .y_desc(label)
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| metres(*v))
        .light_line_style(RGBColor(238, 238, 238))
        .draw()?;
    for (z, name) in walls.into_iter().flat_map(|w| [(w[0], "floor"), (w[1], "surface")]) {
        if z > range.0 && z < range.1 {
            chart.draw_series(LineSeries::new([(0.0, z), (span, z)], BLACK.stroke_width(1)))?;
            chart.draw_series([EmptyElement::at((0.0, z)) + Text::new(name, (6, -16), ("sans-serif", 12))])?;
        }
    }
    // Bands under the fixes, the lines over them: with hundreds of cycles the dots would hide them.
    let series = [
        (Which::Filtered, FILTERED, "filtered, 95 % band"),
        (Which::Smoothed, SMOOTHED, "smoothed, 95 % band"),
    ];
    for (which, colour, _) in series {
        for run in runs(times, tracked, which) {
            let band = |sign: f64| {
                run.iter()
                    .map(move |(t, e)| (*t, e.position_m[axis] + sign * NORMAL_95 * e.error.sigma_m[axis]))
            };
            let polygon: Vec<(f64, f64)> = band(1.0).chain(band(-1.0).rev()).collect();
            chart.draw_series([Polygon::new(polygon, colour.mix(0.15))])?;
        }
    }
    let dot_px = if times.len() > 300 { 1 } else { 2 };
    chart
        .draw_series(
            log.cycles
                .iter()
                .zip(times)
                .filter_map(|(c, t)| c.fix.as_ref().map(|f| (*t, f.position_m[axis])))
                .map(|p| Circle::new(p, dot_px, FIX_GREY.filled())),
        )?
        .label("logged fix")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, FIX_GREY.filled()));
    for (which, colour, name) in series {
        for (k, run) in runs(times, tracked, which).into_iter().enumerate() {
            let line = chart.draw_series(LineSeries::new(
                run.iter().map(|(t, e)| (*t, e.position_m[axis])),
                colour.stroke_width(if times.len() > 300 { 1 } else { 2 }),
            ))?;
            if k == 0 {
                line.label(name)
                    .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], colour.mix(0.35).filled()));
            }
        }
    }
    if walls.is_some() {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    Ok(())
}
