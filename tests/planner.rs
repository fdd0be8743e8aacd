//! `fishloc gdop`: the planner's numbers against an independent brute-force computation.

mod common;

use fishloc::config::Config;
use fishloc::core::solution::SolverSettings;
use fishloc::tools::planner;

/// Inverse of a symmetric positive-definite 4x4 matrix by Gauss-Jordan elimination with
/// partial pivoting (independent of the library's Cholesky).
fn invert(mut a: [[f64; 4]; 4]) -> Option<[[f64; 4]; 4]> {
    let mut inv = [[0.0; 4]; 4];
    for (i, row) in inv.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for col in 0..4 {
        let pivot = (col..4).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        inv.swap(col, pivot);
        let p = a[col][col];
        for k in 0..4 {
            a[col][k] /= p;
            inv[col][k] /= p;
        }
        for r in 0..4 {
            if r != col {
                let f = a[r][col];
                for k in 0..4 {
                    a[r][k] -= f * a[col][k];
                    inv[r][k] -= f * inv[col][k];
                }
            }
        }
    }
    Some(inv)
}

/// H^T H with rows [unit vector from speaker to p, 1] (bias column in metres).
fn normal(speakers: &[[f64; 3]], p: [f64; 3]) -> [[f64; 4]; 4] {
    let mut n = [[0.0; 4]; 4];
    for s in speakers {
        let d = [p[0] - s[0], p[1] - s[1], p[2] - s[2]];
        let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let h = [d[0] / r, d[1] / r, d[2] / r, 1.0];
        for i in 0..4 {
            for j in 0..4 {
                n[i][j] += h[i] * h[j];
            }
        }
    }
    n
}

fn gdop(speakers: &[[f64; 3]], p: [f64; 3]) -> Option<f64> {
    let g = invert(normal(speakers, p))?;
    Some((g[0][0] + g[1][1] + g[2][2] + g[3][3]).sqrt())
}

/// Plain Newton iteration on the four noiseless pseudoranges (equal weights), as many steps
/// and the same stopping rule as the configured solver.
fn converges(speakers: &[[f64; 3]], truth: [f64; 3], start: [f64; 3], iterations: usize, step_m: f64) -> bool {
    let range =
        |a: [f64; 3], b: [f64; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let mut x = [start[0], start[1], start[2], 0.0];
    for _ in 0..iterations {
        let p = [x[0], x[1], x[2]];
        let mut n = [[0.0; 4]; 4];
        let mut g = [0.0; 4];
        for s in speakers {
            let r = range(p, *s);
            let h = [(p[0] - s[0]) / r, (p[1] - s[1]) / r, (p[2] - s[2]) / r, 1.0];
            let residual = range(truth, *s) - (r + x[3]);
            for i in 0..4 {
                g[i] += h[i] * residual;
                for j in 0..4 {
                    n[i][j] += h[i] * h[j];
                }
            }
        }
        let Some(inv) = invert(n) else { return false };
        let step: Vec<f64> = (0..4).map(|i| (0..4).map(|j| inv[i][j] * g[j]).sum()).collect();
        for k in 0..4 {
            x[k] += step[k];
        }
        if !x.iter().all(|v| v.is_finite()) {
            return false;
        }
        if step.iter().map(|v| v * v).sum::<f64>().sqrt() < step_m {
            return range([x[0], x[1], x[2]], truth) <= 0.01;
        }
    }
    false
}

#[test]
fn planner_matches_a_brute_force_computation_on_a_coarse_grid() {
    let config = Config::default();
    let speakers = config.speaker_positions();
    let settings = SolverSettings::new(&config.setup());
    let sigmas: Vec<f64> = config.speakers.iter().map(|s| s.sigma_m).collect();
    let start = [0.0, 0.0, 1.0];
    let grid = planner::grid(&config.tank, 0.5).unwrap();
    let analysis = planner::analyse(&settings, &sigmas, &grid, 0.5, start, &mut |_| {}).unwrap();
    assert_eq!(analysis.cells.len(), grid.len());

    let (mut classes, mut unsolvable, mut usable_sum, mut disagreements) = ([0usize; 4], 0usize, 0.0, 0usize);
    for cell in &analysis.cells {
        let p = cell.position_m;
        let g = gdop(&speakers, p);
        match (g, cell.gdop) {
            (Some(a), Some(b)) => assert!((a - b).abs() < 1e-9 * a.max(1.0), "GDOP at {p:?}: {a} vs {b}"),
            (a, b) => panic!("GDOP at {p:?}: {a:?} vs {b:?}"),
        }
        let ok = converges(
            &speakers,
            p,
            start,
            config.solver.max_iterations,
            config.solver.convergence_m,
        );
        disagreements += usize::from(ok != cell.converged);
        match g.filter(|_| ok) {
            None => unsolvable += 1,
            Some(g) => {
                let class = [5.0, 10.0, 20.0].iter().position(|&e| g < e).unwrap_or(3);
                classes[class] += 1;
                if class < 3 {
                    usable_sum += g;
                }
            }
        }
    }
    // Both solvers run the same Newton steps; only a cell at the edge of convergence could differ.
    assert!(
        disagreements <= grid.len() / 200,
        "{disagreements} of {} cells disagree",
        grid.len()
    );
    let n = grid.len() as f64;
    let s = analysis.summary;
    for k in 0..4 {
        assert!(
            (s.gdop_classes[k] - classes[k] as f64 / n).abs() < 0.01,
            "class {k}: {s:?} vs {classes:?}"
        );
    }
    assert!((s.unsolvable - unsolvable as f64 / n).abs() < 0.01, "{s:?}");
    let usable = classes[..3].iter().sum::<usize>();
    assert!((s.mean_gdop_usable - usable_sum / usable as f64).abs() < 0.05, "{s:?}");
    // The authors' geometry: most of the tank is usable, with a moderate mean GDOP.
    assert!(s.usable > 0.8 && s.usable < 0.92, "{s:?}");
    assert!(s.mean_gdop_usable > 5.0 && s.mean_gdop_usable < 7.5, "{s:?}");
}

#[test]
fn gdop_command_prints_the_shares_and_writes_csv_and_png() {
    let tmp = tempfile::tempdir().unwrap();
    let (csv, png) = (tmp.path().join("g.csv"), tmp.path().join("g.png"));
    let out = common::fishloc()
        .args(["gdop", "--resolution", "0.5", "--start", "0,0,1", "--csv"])
        .arg(&csv)
        .arg("--png")
        .arg(&png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8(out.stdout).unwrap();
    for label in [
        "GDOP  0-5",
        "GDOP  5-10",
        "GDOP 10-20",
        "GDOP >= 20",
        "unsolvable",
        "mean GDOP",
        "unique fix",
        "ambiguous",
        "GDOP over",
        "missed",
    ] {
        assert!(stdout.contains(label), "{label} missing in {stdout}");
    }
    let cells = planner::grid(&Config::default().tank, 0.5).unwrap().len();
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().next(), Some("x_m,y_m,z_m,gdop,converged,own"));
    assert_eq!(text.lines().count(), cells + 1);
    assert_eq!(common::png_size(&png), planner::png_size());
}

#[test]
fn suggest_finds_the_move_that_most_enlarges_the_unique_fix_volume_of_a_poor_layout() {
    // Three speakers high up and one just below them: a poor vertical geometry.
    let mut config = Config::default();
    config.speakers[2].position_m = [2.42, 2.42, 1.9];
    config.speakers[3].position_m = [3.0, 0.0, 1.7];
    let settings = SolverSettings::new(&config.setup());
    let sigmas = vec![0.03; 4];
    let grid = planner::grid(&config.tank, 0.9).unwrap();
    let start = [0.0, 0.0, 1.0];
    let unique = |s: &SolverSettings| {
        planner::analyse(s, &sigmas, &grid, 0.9, start, &mut |_| {})
            .unwrap()
            .summary
            .own
            .unique
    };
    let best = planner::suggest(&settings, &sigmas, &grid, 1.2, &mut |_| {})
        .unwrap()
        .expect("a move that helps");
    assert!(best.unique_after > best.unique_before, "{best:?}");
    // The shares are fishloc's own solver's, as the full analysis counts them.
    assert!((best.unique_before - unique(&settings)).abs() < 1e-12);
    let moved = |speaker: usize, to: [f64; 3]| {
        let mut m = settings.clone();
        m.speakers[speaker] = to;
        m
    };
    assert!((unique(&moved(best.speaker, best.to_m)) - best.unique_after).abs() < 1e-12);
    assert!(config.tank.contains_with_margin(best.to_m, -config.tank.margin_m()));
    // No other candidate move does better (a sample of them, through the full analysis).
    let inset = config.tank.margin_m();
    let candidates: Vec<[f64; 3]> = planner::grid(&config.tank, 1.2)
        .unwrap()
        .into_iter()
        .filter(|&p| config.tank.contains_with_margin(p, -inset))
        .collect();
    for speaker in 0..4 {
        for &to in candidates.iter().step_by(3) {
            let after = unique(&moved(speaker, to));
            assert!(
                after <= best.unique_after + 1e-12,
                "S{} to {to:?}: {after}",
                speaker + 1
            );
        }
    }
}
