//! The speakers: named, placed apart from each other and out of one plane, so that a fix with
//! clock bias has a unique answer.

use super::check::{positive, Invalid};
use crate::core::geometry::{distance, rms_distance_from_best_plane};
use crate::core::setup::Speaker;

/// Smallest distance (m) two speakers may be apart before they count as coincident.
const MIN_SPEAKER_SEPARATION_M: f64 = 0.05;
/// Smallest rms distance (m) of the speakers from their best-fit plane.
const MIN_OUT_OF_PLANE_M: f64 = 0.05;
/// Largest speaker coordinate (m): far beyond any tank, and small enough that the geometry
/// checks' sums of squares cannot overflow to NaN.
const MAX_COORDINATE_M: f64 = 1.0e4;

pub(super) fn validate(speakers: &[Speaker]) -> Result<(), Invalid> {
    if speakers.len() < 4 {
        return Err(Invalid::new(
            "speakers",
            format!(
                "{} speaker(s) configured; a 3D fix with clock bias needs at least 4",
                speakers.len()
            ),
        ));
    }
    for (i, s) in speakers.iter().enumerate() {
        let key = |field: &str| format!("speakers[{i}].{field}");
        if s.name.trim().is_empty() {
            return Err(Invalid::new(key("name"), "is empty"));
        }
        if speakers[..i].iter().any(|o| o.name == s.name) {
            return Err(Invalid::new(
                key("name"),
                format!("`{}` is used by another speaker", s.name),
            ));
        }
        if !s
            .position_m
            .iter()
            .all(|v| v.is_finite() && v.abs() <= MAX_COORDINATE_M)
        {
            return Err(Invalid::new(
                key("position_m"),
                format!("must be three finite numbers within {MAX_COORDINATE_M} m of the origin"),
            ));
        }
        positive(&key("sigma_m"), s.sigma_m)?;
        for (j, o) in speakers[..i].iter().enumerate() {
            let d = distance(s.position_m, o.position_m);
            if d < MIN_SPEAKER_SEPARATION_M {
                return Err(Invalid::new(
                    key("position_m"),
                    format!("coincides with speakers[{j}] ({d:.3} m apart): speakers must be distinct"),
                ));
            }
        }
    }
    let out_of_plane = rms_distance_from_best_plane(speakers.iter().map(|s| s.position_m));
    // Written so that NaN (coordinates so large the scatter overflows) is refused too.
    if out_of_plane.is_nan() || out_of_plane < MIN_OUT_OF_PLANE_M {
        return Err(Invalid::new(
            "speakers",
            format!(
                "the speakers are coplanar or collinear (rms {out_of_plane:.3} m from their best-fit plane): \
                 the position is ambiguous; move at least one speaker out of the plane of the others"
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use super::super::{Config, DEFAULT_TOML};

    #[test]
    fn too_few_speakers_is_refused() {
        let cut = DEFAULT_TOML.rfind("[[speakers]]").unwrap();
        let tail = &DEFAULT_TOML[cut..];
        let tank = tail.find("[tank]").unwrap();
        let text = format!("{}{}", &DEFAULT_TOML[..cut], &tail[tank..]);
        let e = refused(Config::from_toml_str(&text, "t"));
        assert!(e.contains("`speakers`") && e.contains("at least 4"), "{e}");
    }

    #[test]
    fn coincident_speakers_are_refused() {
        let e = refused(edited(|t| t.replace("[3.42, 0.0, 1.5494]", "[-2.42, 2.42, 2.0]")));
        assert!(e.contains("speakers[3].position_m") && e.contains("coincides"), "{e}");
    }

    #[test]
    fn coplanar_speakers_are_refused() {
        let e = refused(edited(|t| {
            t.replace("2.1376]", "1.0]")
                .replace("2.0]", "1.0]")
                .replace("0.20144]", "1.0]")
                .replace("1.5494]", "1.0]")
        }));
        assert!(e.contains("coplanar"), "{e}");
    }
}
