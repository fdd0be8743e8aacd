//! Geometry planner: where in the tank the configured speakers give a usable fix.
//!
//! Input: speaker positions, the tank, the solver settings, a grid resolution and the solver's
//! start guess (the paper used (0, 0, 1)).
//! Output: an [`Analysis`]: for each grid cell inside the tank (cell centres on a cubic lattice of
//! `resolution_m`, each standing for the same volume) its GDOP ([`solution::dop_at`]), whether
//! Gauss-Newton from the start guess, on noiseless pseudoranges with zero clock bias, converges to
//! it within [`CONVERGED_WITHIN_M`] (the paper's method), and what fishloc's own solver
//! ([`solution::solve`]: Bancroft's two roots, the tank, the GDOP limit at the fix) makes of the
//! same pseudoranges ([`OwnFix`]); and a [`Summary`] of the volume shares of both. Also the
//! CSV and, with the `tools` feature, the PNG (horizontal slices coloured by GDOP, speakers marked,
//! like the paper's Fig. 5), and [`suggest`]: the single speaker move that most enlarges the volume where
//! fishloc's own solver gives a unique fix.

use std::io::Write;
use std::path::{Path, PathBuf};

#[cfg(feature = "tools")]
use plotters::prelude::*;

use crate::config::{distance, Tank};
use crate::core::solution::{self, Measurement, SolverSettings};

/// A solve counts as converged to the grid point when it ends this close to it (m).
pub const CONVERGED_WITHIN_M: f64 = 0.01;
/// Upper edges of the GDOP classes reported; the last class is GDOP >= 20.
pub const GDOP_CLASS_EDGES: [f64; 3] = [5.0, 10.0, 20.0];
/// Horizontal slices drawn in the PNG.
#[cfg(feature = "tools")]
const PNG_SLICES: usize = 4;
/// Pixels per slice panel side.
#[cfg(feature = "tools")]
const PANEL_PX: u32 = 440;

#[derive(Debug, thiserror::Error)]
pub enum PlannerError {
    #[error("resolution {0} m must be a positive finite number")]
    Resolution(f64),
    #[error("resolution {resolution_m} m gives {cells} grid cells; the limit is {limit}")]
    TooManyCells {
        resolution_m: f64,
        cells: usize,
        limit: usize,
    },
    #[error("start guess {0:?} must be three finite numbers")]
    Start([f64; 3]),
    #[error("the tank holds no grid cell at resolution {0} m")]
    EmptyGrid(f64),
    #[error("{path}: cannot write: {reason}")]
    Write { path: PathBuf, reason: String },
}

/// Grid cells above this are refused (memory and time).
const MAX_CELLS: usize = 20_000_000;

/// One grid cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cell {
    pub position_m: [f64; 3],
    /// `None` where the geometry is singular.
    pub gdop: Option<f64>,
    /// Whether the solver from the start guess converged to this cell.
    pub converged: bool,
    /// What fishloc's own solver gives here (`None` when not asked).
    pub own: Option<OwnFix>,
}

/// fishloc's own solver on a cell's noiseless pseudoranges, with no previous fix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OwnFix {
    /// A fix at the cell within the GDOP limit: Bancroft's other root lies outside the tank, is
    /// no solution, or lies within the fix's error.
    Unique,
    /// Both roots lie inside the tank, apart: refused as `ambiguous` unless a previous fix within
    /// half their separation reaches only the true one.
    Ambiguous { separation_m: f64 },
    /// A fix at the cell, refused for its GDOP.
    GdopExceeded,
    /// No fix at the cell (another root, or no convergence).
    Missed,
}

impl OwnFix {
    /// The CSV's `own` column.
    pub fn code(self) -> &'static str {
        match self {
            OwnFix::Unique => "fix",
            OwnFix::Ambiguous { .. } => "ambiguous",
            OwnFix::GdopExceeded => "gdop",
            OwnFix::Missed => "missed",
        }
    }
}

impl Cell {
    /// Converged, with a finite GDOP.
    pub fn solvable_gdop(&self) -> Option<f64> {
        self.gdop.filter(|_| self.converged)
    }
}

/// Volume shares (fractions of the grid cells inside the tank).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    pub cells: usize,
    /// Solvable cells with GDOP in [0, 5), [5, 10), [10, 20) and [20, inf).
    pub gdop_classes: [f64; 4],
    /// Cells the solver did not converge to (or with singular geometry).
    pub unsolvable: f64,
    /// Solvable with GDOP < 20: a fix the default solver limit accepts.
    pub usable: f64,
    /// Mean GDOP over the solvable cells with GDOP < 20.
    pub mean_gdop_usable: f64,
    /// Mean GDOP over all solvable cells.
    pub mean_gdop_solvable: f64,
    /// fishloc's own solver ([`OwnFix`]), as shares of the cells it was asked about.
    pub own: OwnSummary,
}

/// Volume shares of fishloc's own solver's answers.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OwnSummary {
    pub unique: f64,
    pub ambiguous: f64,
    pub gdop_exceeded: f64,
    pub missed: f64,
    /// Mean GDOP over the unique cells.
    pub mean_gdop_unique: f64,
    /// Median separation of the two roots over the ambiguous cells (m).
    pub median_separation_m: f64,
}

#[derive(Debug, Clone)]
pub struct Analysis {
    pub resolution_m: f64,
    pub start_m: [f64; 3],
    pub speakers: Vec<[f64; 3]>,
    /// The solver's GDOP limit the own view applied.
    pub gdop_limit: f64,
    pub cells: Vec<Cell>,
    pub summary: Summary,
}

/// Cell centres inside `tank` on a lattice of `resolution_m` (x, y centred on the origin, z from
/// the floor), ordered by z, then y, then x.
pub fn grid(tank: &Tank, resolution_m: f64) -> Result<Vec<[f64; 3]>, PlannerError> {
    if !(resolution_m.is_finite() && resolution_m > 0.0) {
        return Err(PlannerError::Resolution(resolution_m));
    }
    let (half_x, half_y) = match tank {
        Tank::Cylinder { radius_m, .. } => (*radius_m, *radius_m),
        Tank::Box { size_m, .. } => (size_m[0] / 2.0, size_m[1] / 2.0),
    };
    let steps = |extent: f64| (extent / resolution_m).round().max(1.0) as usize;
    let (nx, ny, nz) = (steps(2.0 * half_x), steps(2.0 * half_y), steps(tank.depth_m()));
    let cells = nx.saturating_mul(ny).saturating_mul(nz);
    if cells > MAX_CELLS {
        return Err(PlannerError::TooManyCells {
            resolution_m,
            cells,
            limit: MAX_CELLS,
        });
    }
    let centre = |i: usize, n: usize, lo: f64, extent: f64| lo + (i as f64 + 0.5) * extent / n as f64;
    let mut points = Vec::new();
    for k in 0..nz {
        let z = centre(k, nz, 0.0, tank.depth_m());
        for j in 0..ny {
            let y = centre(j, ny, -half_y, 2.0 * half_y);
            for i in 0..nx {
                let p = [centre(i, nx, -half_x, 2.0 * half_x), y, z];
                if tank.contains_with_margin(p, 0.0) {
                    points.push(p);
                }
            }
        }
    }
    if points.is_empty() {
        return Err(PlannerError::EmptyGrid(resolution_m));
    }
    Ok(points)
}

/// Analyses every cell of `grid` (made by [`grid`] at `resolution_m`) for the speakers of
/// `settings`, each with its 1-sigma from `sigmas_m`.
/// `progress` is called with the number of cells done, now and then.
pub fn analyse(
    settings: &SolverSettings,
    sigmas_m: &[f64],
    grid: &[[f64; 3]],
    resolution_m: f64,
    start_m: [f64; 3],
    progress: &mut dyn FnMut(usize),
) -> Result<Analysis, PlannerError> {
    if !start_m.iter().all(|v| v.is_finite()) {
        return Err(PlannerError::Start(start_m));
    }
    let mut measurements = unset_measurements(sigmas_m);
    let start = [start_m[0], start_m[1], start_m[2], 0.0];
    let mut cells = Vec::with_capacity(grid.len());
    for (n, &p) in grid.iter().enumerate() {
        let mut cell = analyse_cell(settings, &mut measurements, p, start);
        cell.own = Some(own_fix(settings, &measurements, p));
        cells.push(cell);
        if n % 4096 == 4095 {
            progress(n + 1);
        }
    }
    progress(grid.len());
    let summary = summarise(&cells);
    Ok(Analysis {
        resolution_m,
        start_m,
        speakers: settings.speakers.clone(),
        gdop_limit: settings.gdop_limit,
        cells,
        summary,
    })
}

fn analyse_cell(settings: &SolverSettings, measurements: &mut [Measurement], p: [f64; 3], start: [f64; 4]) -> Cell {
    let gdop = solution::dop_at(&settings.speakers, p).map(|d| d.gdop);
    for m in measurements.iter_mut() {
        m.pseudorange_m = distance(settings.speakers[m.speaker], p);
    }
    let converged = gdop.is_some()
        && solution::gauss_newton(settings, measurements, start)
            .is_ok_and(|fit| distance([fit.state[0], fit.state[1], fit.state[2]], p) <= CONVERGED_WITHIN_M);
    Cell {
        position_m: p,
        gdop,
        converged,
        own: None,
    }
}

/// One measurement per speaker with its sigma, the pseudorange set per cell.
fn unset_measurements(sigmas_m: &[f64]) -> Vec<Measurement> {
    sigmas_m
        .iter()
        .enumerate()
        .map(|(speaker, &sigma_m)| Measurement {
            speaker,
            pseudorange_m: 0.0,
            sigma_m,
        })
        .collect()
}

/// [`solution::solve`] on the cell's noiseless pseudoranges (`measurements`, as
/// [`analyse_cell`] left them).
fn own_fix(settings: &SolverSettings, measurements: &[Measurement], p: [f64; 3]) -> OwnFix {
    own_fix_and_gdop(settings, measurements, p).0
}

/// [`own_fix`], with the GDOP at a unique fix.
fn own_fix_and_gdop(settings: &SolverSettings, measurements: &[Measurement], p: [f64; 3]) -> (OwnFix, Option<f64>) {
    let at_cell = |s: &solution::Solution| distance(s.position_m, p) <= CONVERGED_WITHIN_M;
    match solution::solve(settings, measurements) {
        Ok(fix) if at_cell(&fix) => (OwnFix::Unique, Some(fix.dop.gdop)),
        Err(rejected) => match rejected.reason {
            solution::Rejection::Ambiguous { separation_m, .. } => (OwnFix::Ambiguous { separation_m }, None),
            solution::Rejection::GdopExceeded { .. } if rejected.attempt.as_ref().is_some_and(at_cell) => {
                (OwnFix::GdopExceeded, None)
            }
            _ => (OwnFix::Missed, None),
        },
        Ok(_) => (OwnFix::Missed, None),
    }
}

/// Volume shares of `cells`.
pub fn summarise(cells: &[Cell]) -> Summary {
    let n = cells.len().max(1) as f64;
    let mut classes = [0usize; 4];
    let (mut unsolvable, mut usable) = (0usize, 0usize);
    let (mut sum_usable, mut sum_solvable) = (0.0, 0.0);
    for c in cells {
        match c.solvable_gdop() {
            None => unsolvable += 1,
            Some(g) => {
                let class = GDOP_CLASS_EDGES.iter().position(|&edge| g < edge).unwrap_or(3);
                classes[class] += 1;
                sum_solvable += g;
                if class < 3 {
                    usable += 1;
                    sum_usable += g;
                }
            }
        }
    }
    let solvable = cells.len() - unsolvable;
    let mean = |sum: f64, count: usize| if count == 0 { f64::NAN } else { sum / count as f64 };
    Summary {
        cells: cells.len(),
        gdop_classes: classes.map(|c| c as f64 / n),
        unsolvable: unsolvable as f64 / n,
        usable: usable as f64 / n,
        mean_gdop_usable: mean(sum_usable, usable),
        mean_gdop_solvable: mean(sum_solvable, solvable),
        own: summarise_own(cells),
    }
}

fn summarise_own(cells: &[Cell]) -> OwnSummary {
    let asked: Vec<(OwnFix, Option<f64>)> = cells.iter().filter_map(|c| c.own.map(|o| (o, c.gdop))).collect();
    let n = asked.len().max(1) as f64;
    let share = |code: &str| asked.iter().filter(|(o, _)| o.code() == code).count() as f64 / n;
    let unique_gdops: Vec<f64> = asked
        .iter()
        .filter(|(o, _)| *o == OwnFix::Unique)
        .filter_map(|(_, g)| *g)
        .collect();
    let mut separations: Vec<f64> = asked
        .iter()
        .filter_map(|(o, _)| match o {
            OwnFix::Ambiguous { separation_m } => Some(*separation_m),
            _ => None,
        })
        .collect();
    separations.sort_by(f64::total_cmp);
    OwnSummary {
        unique: share("fix"),
        ambiguous: share("ambiguous"),
        gdop_exceeded: share("gdop"),
        missed: share("missed"),
        mean_gdop_unique: if unique_gdops.is_empty() {
            f64::NAN
        } else {
            unique_gdops.iter().sum::<f64>() / unique_gdops.len() as f64
        },
        median_separation_m: separations.get(separations.len() / 2).copied().unwrap_or(f64::NAN),
    }
}

/// The summary as the `fishloc gdop` report prints it.
pub fn format_summary(analysis: &Analysis) -> String {
    let s = &analysis.summary;
    let pct = |v: f64| format!("{:5.1} %", 100.0 * v);
    // The own view's exceptions are small volumes: two decimals.
    let pct2 = |v: f64| format!("{:6.2} %", 100.0 * v);
    format!(
        "{} cells of {:.3} m, start ({}, {}, {})\n\
         GDOP  0-5   {}\n\
         GDOP  5-10  {}\n\
         GDOP 10-20  {}\n\
         GDOP >= 20  {}\n\
         unsolvable  {}\n\
         solvable with GDOP < 20: {}, mean GDOP there {:.2} (all solvable: {:.2})\n\
         fishloc's solver (Bancroft's roots, no previous fix, GDOP limit {} at the fix):\n\
         unique fix  {}, mean GDOP there {:.2}\n\
         ambiguous   {} (both roots inside the tank, median {:.2} m apart)\n\
         GDOP over   {}\n\
         missed      {}\n",
        s.cells,
        analysis.resolution_m,
        analysis.start_m[0],
        analysis.start_m[1],
        analysis.start_m[2],
        pct(s.gdop_classes[0]),
        pct(s.gdop_classes[1]),
        pct(s.gdop_classes[2]),
        pct(s.gdop_classes[3]),
        pct(s.unsolvable),
        pct(s.usable),
        s.mean_gdop_usable,
        s.mean_gdop_solvable,
        analysis.gdop_limit,
        pct2(s.own.unique),
        s.own.mean_gdop_unique,
        pct2(s.own.ambiguous),
        s.own.median_separation_m,
        pct2(s.own.gdop_exceeded),
        pct2(s.own.missed),
    )
}

/// Writes one line per cell: x, y, z, GDOP (empty when singular), converged (0/1), fishloc's own
/// solver ([`OwnFix::code`], empty when not asked).
pub fn write_csv(analysis: &Analysis, path: &Path) -> Result<(), PlannerError> {
    let write_err = |e: std::io::Error| PlannerError::Write {
        path: path.into(),
        reason: e.to_string(),
    };
    let mut out = std::io::BufWriter::new(std::fs::File::create(path).map_err(write_err)?);
    writeln!(out, "x_m,y_m,z_m,gdop,converged,own").map_err(write_err)?;
    for c in &analysis.cells {
        let [x, y, z] = c.position_m;
        let gdop = c.gdop.map_or(String::new(), |g| format!("{g:.4}"));
        let own = c.own.map_or("", OwnFix::code);
        writeln!(out, "{x:.4},{y:.4},{z:.4},{gdop},{},{own}", u8::from(c.converged)).map_err(write_err)?;
    }
    out.flush().map_err(write_err)
}

/// The single speaker move found by [`suggest`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Suggestion {
    pub speaker: usize,
    pub from_m: [f64; 3],
    pub to_m: [f64; 3],
    /// Share of the evaluation grid where fishloc's own solver gives a unique fix within the
    /// GDOP limit ([`OwnFix::Unique`]), before and after the move.
    pub unique_before: f64,
    pub unique_after: f64,
}

/// How much of a grid fishloc's own solver fixes uniquely: a move's score in [`suggest`].
#[derive(Debug, Clone, Copy, PartialEq)]
struct Coverage {
    /// Cells with a unique fix within the GDOP limit ([`OwnFix::Unique`]).
    unique: usize,
    /// Mean GDOP over them.
    mean_gdop: f64,
}

impl Coverage {
    /// More unique cells; of as many, the lower mean GDOP (a coarse grid saturates).
    fn beats(&self, other: &Coverage) -> bool {
        self.unique > other.unique || (self.unique == other.unique && self.mean_gdop < other.mean_gdop)
    }
}

/// fishloc's own solver over `grid`, on noiseless pseudoranges and with no previous fix.
fn coverage(settings: &SolverSettings, measurements: &mut [Measurement], grid: &[[f64; 3]]) -> Coverage {
    let (mut unique, mut sum_gdop) = (0, 0.0);
    for &p in grid {
        for m in measurements.iter_mut() {
            m.pseudorange_m = distance(settings.speakers[m.speaker], p);
        }
        if let (OwnFix::Unique, Some(gdop)) = own_fix_and_gdop(settings, measurements, p) {
            unique += 1;
            sum_gdop += gdop;
        }
    }
    Coverage {
        unique,
        mean_gdop: if unique == 0 {
            f64::INFINITY
        } else {
            sum_gdop / unique as f64
        },
    }
}

/// Tries moving each speaker to each candidate position (a lattice of `candidate_spacing_m`
/// inside the tank walls, at least the tank margin from them) and returns the single move that
/// most increases the share of `evaluation_grid` where fishloc's own solver gives a unique fix
/// ([`OwnFix::Unique`]: what the receiver gets, not the paper's method), of moves as good the one
/// with the lowest mean GDOP there; `None` when no move improves on the layout as it is.
/// `progress` is called with the number of candidate moves tried.
pub fn suggest(
    settings: &SolverSettings,
    sigmas_m: &[f64],
    evaluation_grid: &[[f64; 3]],
    candidate_spacing_m: f64,
    progress: &mut dyn FnMut(usize),
) -> Result<Option<Suggestion>, PlannerError> {
    let candidates = candidate_positions(&settings.tank, candidate_spacing_m)?;
    let mut measurements = unset_measurements(sigmas_m);
    let share = |c: Coverage| c.unique as f64 / evaluation_grid.len().max(1) as f64;
    let before = coverage(settings, &mut measurements, evaluation_grid);
    let mut best: Option<(Coverage, Suggestion)> = None;
    let mut moved = settings.clone();
    let mut tried = 0;
    for speaker in 0..settings.speakers.len() {
        for &to in &candidates {
            tried += 1;
            let clashes =
                settings.speakers.iter().enumerate().any(|(j, &s)| {
                    j != speaker && distance(s, to) < 2.0 * CONVERGED_WITHIN_M + candidate_spacing_m / 4.0
                });
            if clashes {
                continue;
            }
            moved.speakers.clone_from(&settings.speakers);
            moved.speakers[speaker] = to;
            let after = coverage(&moved, &mut measurements, evaluation_grid);
            if after.beats(&best.map_or(before, |(b, _)| b)) {
                let suggestion = Suggestion {
                    speaker,
                    from_m: settings.speakers[speaker],
                    to_m: to,
                    unique_before: share(before),
                    unique_after: share(after),
                };
                best = Some((after, suggestion));
            }
            progress(tried);
        }
    }
    Ok(best.map(|(_, s)| s))
}

/// Number of candidate moves [`suggest`] tries (for a progress bar).
pub fn suggest_moves(tank: &Tank, speakers: usize, candidate_spacing_m: f64) -> Result<usize, PlannerError> {
    Ok(candidate_positions(tank, candidate_spacing_m)?.len() * speakers)
}

/// Where [`suggest`] tries a speaker: a lattice of `spacing_m` at least the tank's margin inside it.
fn candidate_positions(tank: &Tank, spacing_m: f64) -> Result<Vec<[f64; 3]>, PlannerError> {
    let inset = tank.margin_m();
    Ok(grid(tank, spacing_m)?
        .into_iter()
        .filter(|&p| tank.contains_with_margin(p, -inset))
        .collect())
}

/// Colour of a GDOP value on the 0-20 scale (dark blue, good, through green and yellow to red);
/// GDOP >= 20 is dark red, an unsolvable cell light grey.
#[cfg(feature = "tools")]
pub fn gdop_colour(gdop: Option<f64>) -> RGBColor {
    const STOPS: [(f64, [u8; 3]); 5] = [
        (0.0, [48, 18, 140]),
        (5.0, [30, 120, 200]),
        (10.0, [60, 190, 90]),
        (15.0, [240, 220, 40]),
        (20.0, [230, 60, 30]),
    ];
    let Some(g) = gdop else {
        return RGBColor(215, 215, 215);
    };
    if g >= 20.0 {
        return RGBColor(120, 10, 10);
    }
    let g = g.max(0.0);
    let i = STOPS
        .iter()
        .rposition(|(edge, _)| g >= *edge)
        .unwrap_or(0)
        .min(STOPS.len() - 2);
    let (lo, a) = STOPS[i];
    let (hi, b) = STOPS[i + 1];
    let t = (g - lo) / (hi - lo);
    let mix = |k: usize| (f64::from(a[k]) + t * (f64::from(b[k]) - f64::from(a[k]))).round() as u8;
    RGBColor(mix(0), mix(1), mix(2))
}

/// Colour of a cell in fishloc's own solver's view: a unique fix by its GDOP ([`gdop_colour`]),
/// one refused for its GDOP dark red, an ambiguous cell magenta, a missed one light grey.
#[cfg(feature = "tools")]
pub fn own_colour(cell: &Cell) -> RGBColor {
    match cell.own {
        Some(OwnFix::Unique) => gdop_colour(cell.gdop),
        Some(OwnFix::GdopExceeded) => gdop_colour(Some(f64::INFINITY)),
        Some(OwnFix::Ambiguous { .. }) => RGBColor(210, 40, 200),
        Some(OwnFix::Missed) | None => gdop_colour(None),
    }
}

/// How a view colours a cell.
#[cfg(feature = "tools")]
type CellColour = dyn Fn(&Cell) -> RGBColor;

/// Pixel size of the PNG [`write_png`] draws.
#[cfg(feature = "tools")]
pub fn png_size() -> (u32, u32) {
    (PNG_SLICES as u32 * PANEL_PX, 2 * PANEL_PX + 110)
}

/// Draws up to four horizontal slices (grid levels spread over the depth) twice: above, the
/// paper's view (GDOP of the cells Gauss-Newton from the start guess converges to; grey: it does
/// not), below, fishloc's own solver's ([`own_colour`]); the speakers marked with their heights,
/// and a legend.
#[cfg(feature = "tools")]
pub fn write_png(analysis: &Analysis, tank: &Tank, path: &Path) -> Result<(), PlannerError> {
    let draw_err = |e: String| PlannerError::Write {
        path: path.into(),
        reason: e,
    };
    crate::tools::plot::register_font().map_err(draw_err)?;
    let mut levels: Vec<f64> = analysis.cells.iter().map(|c| c.position_m[2]).collect();
    levels.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    let slices: Vec<f64> = (0..PNG_SLICES.min(levels.len()))
        .map(|k| levels[((k as f64 + 0.5) * levels.len() as f64 / PNG_SLICES.min(levels.len()) as f64) as usize])
        .collect();
    let (half_x, half_y) = match tank {
        Tank::Cylinder { radius_m, .. } => (*radius_m, *radius_m),
        Tank::Box { size_m, .. } => (size_m[0] / 2.0, size_m[1] / 2.0),
    };
    let r = analysis.resolution_m / 2.0;
    let root = BitMapBackend::new(path, png_size()).into_drawing_area();
    let e = |e: DrawingAreaErrorKind<_>| draw_err(e.to_string());
    root.fill(&WHITE).map_err(e)?;
    let (panels, legend) = root.split_vertically(2 * PANEL_PX);
    let areas = panels.split_evenly((2, PNG_SLICES));
    let paper_colour = |c: &Cell| gdop_colour(c.solvable_gdop());
    let views: [(&str, &CellColour); 2] = [("paper", &paper_colour), ("fishloc", &own_colour)];
    for (row, (view, colour)) in views.iter().enumerate() {
        for (area, &z) in areas[row * PNG_SLICES..].iter().zip(&slices) {
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{view}: z = {z:.2} m"), ("sans-serif", 18))
                .margin(6)
                .x_label_area_size(26)
                .y_label_area_size(34)
                .build_cartesian_2d(-half_x..half_x, -half_y..half_y)
                .map_err(e)?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_desc("x (m)")
                .y_desc("y (m)")
                .draw()
                .map_err(e)?;
            chart
                .draw_series(
                    analysis
                        .cells
                        .iter()
                        .filter(|c| (c.position_m[2] - z).abs() < 1e-9)
                        .map(|c| {
                            let [x, y, _] = c.position_m;
                            Rectangle::new([(x - r, y - r), (x + r, y + r)], colour(c).filled())
                        }),
                )
                .map_err(e)?;
            for (i, s) in analysis.speakers.iter().enumerate() {
                let above = s[2] >= z;
                let marker = if above { BLACK.filled() } else { BLACK.stroke_width(2) };
                chart.draw_series([Circle::new((s[0], s[1]), 6, marker)]).map_err(e)?;
                chart
                    .draw_series([Text::new(
                        format!("S{} z={:.2}", i + 1, s[2]),
                        ((s[0] - 0.6).min(half_x - 1.6), s[1] + 0.35),
                        ("sans-serif", 13),
                    )])
                    .map_err(e)?;
            }
        }
    }
    let s = &analysis.summary;
    let lines = [
        format!(
            "paper (above): GDOP where Gauss-Newton from ({}, {}, {}) converges, grey where not; usable (GDOP < 20) \
             {:.1} %, mean GDOP {:.2}",
            analysis.start_m[0],
            analysis.start_m[1],
            analysis.start_m[2],
            100.0 * s.usable,
            s.mean_gdop_usable
        ),
        format!(
            "fishloc (below): GDOP of a unique fix ({:.2} %), magenta ambiguous ({:.2} %), dark red over the GDOP \
             limit {} ({:.2} %), grey missed ({:.2} %); speakers filled above the slice, ring below",
            100.0 * s.own.unique,
            100.0 * s.own.ambiguous,
            analysis.gdop_limit,
            100.0 * s.own.gdop_exceeded,
            100.0 * s.own.missed
        ),
    ];
    for (k, line) in lines.into_iter().enumerate() {
        legend
            .draw(&Text::new(line, (10, 6 + 20 * k as i32), ("sans-serif", 15)))
            .map_err(e)?;
    }
    let bar_left = 60;
    let bar_width = (PNG_SLICES as u32 * PANEL_PX) as i32 - 2 * bar_left;
    for px in 0..bar_width {
        let g = 25.0 * f64::from(px) / f64::from(bar_width);
        let colour = gdop_colour(Some(g));
        legend
            .draw(&Rectangle::new(
                [(bar_left + px, 52), (bar_left + px + 1, 74)],
                colour.filled(),
            ))
            .map_err(e)?;
    }
    for tick in [0, 5, 10, 15, 20, 25] {
        let x = bar_left + bar_width * tick / 25;
        let label = if tick == 25 {
            ">=20".to_string()
        } else {
            tick.to_string()
        };
        legend
            .draw(&Text::new(label, (x - 8, 80), ("sans-serif", 14)))
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    #[test]
    fn grid_cells_fill_the_cylinder() {
        let tank = Config::default().tank;
        let g = grid(&tank, 0.5).unwrap();
        // Cylinder volume / cell volume, to within the staircase at the wall.
        let expected = std::f64::consts::PI * 3.65f64.powi(2) * 2.7 / 0.125;
        assert!(
            (g.len() as f64 - expected).abs() / expected < 0.05,
            "{} vs {expected}",
            g.len()
        );
        assert!(g.iter().all(|&p| tank.contains_with_margin(p, 0.0)));
        assert!(matches!(grid(&tank, 0.0), Err(PlannerError::Resolution(_))));
        assert!(matches!(grid(&tank, 1e-4), Err(PlannerError::TooManyCells { .. })));
    }

    #[cfg(feature = "tools")]
    #[test]
    fn colours_run_from_blue_to_red_and_grey_marks_unsolvable() {
        assert_eq!(gdop_colour(Some(0.0)), RGBColor(48, 18, 140));
        assert_eq!(gdop_colour(Some(19.999)).0, 230);
        assert_eq!(gdop_colour(Some(25.0)), RGBColor(120, 10, 10));
        assert_eq!(gdop_colour(None), RGBColor(215, 215, 215));
    }

    #[test]
    fn summary_shares_add_up() {
        let cell = |gdop: Option<f64>, converged| Cell {
            position_m: [0.0; 3],
            gdop,
            converged,
            own: None,
        };
        let cells = [
            cell(Some(2.0), true),
            cell(Some(7.0), true),
            cell(Some(12.0), true),
            cell(Some(30.0), true),
            cell(Some(3.0), false),
        ];
        let s = summarise(&cells);
        assert_eq!(s.gdop_classes, [0.2, 0.2, 0.2, 0.2]);
        assert_eq!(s.unsolvable, 0.2);
        assert!((s.usable - 0.6).abs() < 1e-12);
        assert!((s.mean_gdop_usable - 7.0).abs() < 1e-12);
        assert!((s.mean_gdop_solvable - 51.0 / 4.0).abs() < 1e-12);
    }

    /// fishloc's own view at cells whose answer the solver's tests establish: beside S4 two
    /// roots 0.6 m apart, both in the tank; mid-tank a unique fix; GDOP 1 is no limit to meet.
    #[test]
    fn the_own_view_names_unique_ambiguous_and_gdop_cells() {
        let settings = SolverSettings::new(&Config::default().setup());
        let sigmas = [0.03; 4];
        let cells = [[0.0, 0.0, 1.0], [3.3, -0.3, 1.65]];
        let a = analyse(&settings, &sigmas, &cells, 0.1, [0.0, 0.0, 1.0], &mut |_| {}).unwrap();
        assert_eq!(a.cells[0].own, Some(OwnFix::Unique));
        let Some(OwnFix::Ambiguous { separation_m }) = a.cells[1].own else {
            panic!("{:?}", a.cells[1].own)
        };
        assert!((separation_m - 0.615).abs() < 0.005, "{separation_m}");
        assert_eq!(a.summary.own.unique, 0.5);
        assert_eq!(a.summary.own.ambiguous, 0.5);
        assert_eq!(a.summary.own.median_separation_m, separation_m);
        assert_eq!(a.summary.own.mean_gdop_unique, a.cells[0].gdop.unwrap());

        let mut strict = settings.clone();
        strict.gdop_limit = 1.0;
        let a = analyse(&strict, &sigmas, &cells[..1], 0.1, [0.0, 0.0, 1.0], &mut |_| {}).unwrap();
        assert_eq!(a.cells[0].own, Some(OwnFix::GdopExceeded));
        assert_eq!(a.summary.own.gdop_exceeded, 1.0);
        assert!(a.summary.own.mean_gdop_unique.is_nan());
    }

    #[test]
    fn the_own_view_over_the_authors_tank_adds_up_and_differs_from_the_papers() {
        let settings = SolverSettings::new(&Config::default().setup());
        let g = grid(&settings.tank, 0.3).unwrap();
        let a = analyse(&settings, &[0.03; 4], &g, 0.3, [0.0, 0.0, 1.0], &mut |_| {}).unwrap();
        let o = a.summary.own;
        assert!((o.unique + o.ambiguous + o.gdop_exceeded + o.missed - 1.0).abs() < 1e-12);
        // Bancroft's start finds the cells the start guess misses around the speakers.
        assert!(o.unique > a.summary.usable, "{o:?} vs {:?}", a.summary);
        let paper_missed_own_fixed = a
            .cells
            .iter()
            .filter(|c| !c.converged && c.own == Some(OwnFix::Unique))
            .count();
        assert!(paper_missed_own_fixed > 0);
        // The CSV carries the own view.
        let path = std::env::temp_dir().join(format!("fishloc-planner-own-{}.csv", std::process::id()));
        write_csv(&a, &path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::remove_file(&path).ok();
        assert!(text.starts_with("x_m,y_m,z_m,gdop,converged,own\n"));
        assert_eq!(
            text.lines().skip(1).filter(|l| l.ends_with(",fix")).count() as f64 / a.cells.len() as f64,
            o.unique
        );
    }
}
