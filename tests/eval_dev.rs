//! The eval-dev recordings (an independent tank generator, ../shared/eval-dev) scored through the
//! library as `fishloc eval --dataset` does, against figures recorded on them.

mod common;

use fishloc::config::Config;
use fishloc::io::dataset;
use fishloc::sim::dataset_eval::{self, Judgement};

/// Figures of `nice target/release/fishloc eval --dataset ../shared/eval-dev` recorded in
/// docs/ACCURACY.md ("Recordings made elsewhere"). They are regression guards, not targets:
/// nothing is tuned to them. When a change moves them for a good reason (measured on the
/// simulator too), run that command and write its `all` row here and in docs/ACCURACY.md.
mod recorded {
    /// Fixes over the 93 solvable recordings.
    pub const FIXES: usize = 90;
    pub const MEDIAN_3D_M: f64 = 0.0584;
    pub const P95_3D_M: f64 = 0.2218;
    pub const WRONG_AND_GOOD: usize = 1;
}

#[test]
fn eval_dev_scores_hold_the_recorded_figures() {
    let Some(dir) = common::eval_dev_dir() else { return };
    let set = dataset::load(&dir, &Config::default()).unwrap();
    let located = dataset_eval::locate_all(&set).unwrap();
    let truths: Vec<_> = set.recordings.iter().map(|r| r.truth.clone()).collect();
    let scores = dataset_eval::score(&truths, &located);
    let all = &scores.all;
    let shown = dataset_eval::format_scores(&scores, true);
    let errors = all.error_3d.as_ref().expect("fixes with a true position");
    assert_eq!(all.false_fixes, 0, "{shown}");
    assert!(all.solvable_fixed + 2 >= recorded::FIXES, "{shown}");
    assert!(errors.median <= 1.20 * recorded::MEDIAN_3D_M, "{shown}");
    assert!(errors.p95 <= 1.25 * recorded::P95_3D_M, "{shown}");
    assert!(all.wrong_and_good <= recorded::WRONG_AND_GOOD, "{shown}");
    // The table and the per-recording judgements agree.
    let wrong = scores
        .recordings
        .iter()
        .filter(|r| r.judgement == Judgement::WrongAndGood)
        .count();
    assert_eq!(wrong, all.wrong_and_good, "{shown}");
    println!("{shown}");
}
