//! The tank: its shape's sizes and the margin a fix must keep from its walls.

use super::check::{non_negative, positive, Invalid};
use crate::core::geometry::Tank;

pub(super) fn validate(tank: &Tank) -> Result<(), Invalid> {
    match tank {
        Tank::Cylinder {
            radius_m,
            depth_m,
            margin_m,
        } => {
            positive("tank.radius_m", *radius_m)?;
            positive("tank.depth_m", *depth_m)?;
            non_negative("tank.margin_m", *margin_m)
        }
        Tank::Box { size_m, margin_m } => {
            for (axis, v) in ["x", "y", "z"].iter().zip(size_m) {
                positive(&format!("tank.size_m ({axis})"), *v)?;
            }
            non_negative("tank.margin_m", *margin_m)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::edited;
    use super::super::Config;

    #[test]
    fn box_tank_parses_and_contains() {
        let c = edited(|t| {
            t.replace(
                "shape = \"cylinder\"\nradius_m = 3.65\ndepth_m = 2.7",
                "shape = \"box\"\nsize_m = [8.0, 8.0, 3.0]",
            )
        })
        .unwrap();
        assert!(c.tank.contains_with_margin([3.9, -3.9, 2.9], 0.0));
        assert!(!c.tank.contains_with_margin([4.1, 0.0, 1.0], 0.0));
    }

    #[test]
    fn cylinder_contains() {
        let t = Config::default().tank;
        assert!(t.admits_fix([0.0, 0.0, 1.0]));
        assert!(!t.admits_fix([3.8, 0.0, 1.0]));
        assert!(!t.admits_fix([0.0, 0.0, 3.0]));
        assert!(!t.admits_fix([f64::NAN, 0.0, 1.0]));
    }
}
