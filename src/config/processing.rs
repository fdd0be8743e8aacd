//! The receiver's processing settings: the capture window, detection and the solver's limits.
//! The window's fit to the sample rate and the sequence, and the detection range's to the
//! stagger, are cross-section checks in `super`.

use super::check::{non_negative, positive, Invalid};
use crate::core::pipeline::MAX_SAMPLE_CLOCK_PPM;
use crate::core::setup::{CaptureSettings, DetectionSettings, SolverLimits};

/// Most refinement passes (`detection.refine_passes`): each one costs a fit per chirp.
pub const MAX_REFINE_PASSES: usize = 5;
/// Most Gauss-Newton iterations per fit: a non-converging fit costs at most this many steps.
pub const MAX_SOLVER_ITERATIONS: usize = 1000;

pub(super) fn validate_capture(capture: &CaptureSettings) -> Result<(), Invalid> {
    positive("capture.window_s", capture.window_s)?;
    non_negative("capture.pre_roll_s", capture.pre_roll_s)
}

pub(super) fn validate_detection(detection: &DetectionSettings) -> Result<(), Invalid> {
    if !detection.threshold_db.is_finite() || detection.threshold_db < 3.0 {
        return Err(Invalid::new(
            "detection.threshold_db",
            format!("{} must be at least 3 dB", detection.threshold_db),
        ));
    }
    let f = detection.first_path_fraction;
    if !(f > 0.0 && f <= 1.0) {
        return Err(Invalid::new(
            "detection.first_path_fraction",
            format!("{f} must be in (0, 1]"),
        ));
    }
    if detection.refine_passes > MAX_REFINE_PASSES {
        return Err(Invalid::new(
            "detection.refine_passes",
            format!("{} must be between 0 and {MAX_REFINE_PASSES}", detection.refine_passes),
        ));
    }
    if !(1..=16).contains(&detection.max_paths) {
        return Err(Invalid::new(
            "detection.max_paths",
            format!("{} must be between 1 and 16", detection.max_paths),
        ));
    }
    positive("detection.max_range_m", detection.max_range_m)
}

pub(super) fn validate_solver(solver: &SolverLimits) -> Result<(), Invalid> {
    positive("solver.gdop_limit", solver.gdop_limit)?;
    if !(1..=MAX_SOLVER_ITERATIONS).contains(&solver.max_iterations) {
        return Err(Invalid::new(
            "solver.max_iterations",
            format!(
                "{} must be between 1 and {MAX_SOLVER_ITERATIONS}",
                solver.max_iterations
            ),
        ));
    }
    positive("solver.convergence_m", solver.convergence_m)?;
    let sigma = solver.sample_clock_sigma_ppm;
    if !(sigma.is_finite() && (0.0..=MAX_SAMPLE_CLOCK_PPM).contains(&sigma)) {
        return Err(Invalid::new(
            "solver.sample_clock_sigma_ppm",
            format!("{sigma} must be between 0 and {MAX_SAMPLE_CLOCK_PPM}"),
        ));
    }
    let p = solver.false_alarm_probability;
    if !(p > 0.0 && p < 1.0) {
        return Err(Invalid::new(
            "solver.false_alarm_probability",
            format!("{p} must be in (0, 1)"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use crate::core::capture::ChannelChoice;

    #[test]
    fn channel_index_parses() {
        let c = edited(|t| t.replace("channel = \"auto\"", "channel = 1")).unwrap();
        assert_eq!(c.capture.channel, ChannelChoice::Index(1));
        let e = refused(edited(|t| t.replace("channel = \"auto\"", "channel = \"left\"")));
        assert!(e.contains("channel"), "{e}");
    }

    #[test]
    fn a_negative_or_missing_sample_clock_sigma() {
        let e = refused(edited(|t| {
            t.replace("sample_clock_sigma_ppm = 100.0", "sample_clock_sigma_ppm = -1.0")
        }));
        assert!(e.contains("solver.sample_clock_sigma_ppm"), "{e}");
        // A configuration written before the key existed gets the default.
        let c = edited(|t| t.replace("sample_clock_sigma_ppm = 100.0", "")).unwrap();
        assert_eq!(
            c.solver.sample_clock_sigma_ppm,
            crate::core::setup::DEFAULT_SAMPLE_CLOCK_SIGMA_PPM
        );
    }

    #[test]
    fn too_many_refine_passes_are_refused() {
        let e = refused(edited(|t| t.replace("refine_passes = 2", "refine_passes = 9")));
        assert!(e.contains("detection.refine_passes"), "{e}");
    }
}
