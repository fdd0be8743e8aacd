//! Geometry of the rig: the water volume ([`Tank`]) and distances between points.
//!
//! Input: positions in the tank frame (metres; origin at the centre of the floor, z up).
//! Output: containment tests, distances, and how far a set of points is from being coplanar.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// The water volume; fixes outside it (less the margin) are rejected.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "lowercase", deny_unknown_fields)]
pub enum Tank {
    /// Vertical cylinder centred on the origin, floor at z = 0.
    Cylinder { radius_m: f64, depth_m: f64, margin_m: f64 },
    /// Box centred on the origin in x and y, floor at z = 0.
    Box { size_m: [f64; 3], margin_m: f64 },
}

impl Tank {
    /// Water depth: the surface is at z = depth.
    pub fn depth_m(&self) -> f64 {
        match self {
            Tank::Cylinder { depth_m, .. } => *depth_m,
            Tank::Box { size_m, .. } => size_m[2],
        }
    }

    pub fn margin_m(&self) -> f64 {
        match self {
            Tank::Cylinder { margin_m, .. } | Tank::Box { margin_m, .. } => *margin_m,
        }
    }

    /// Whether `p` lies inside the tank or less than `margin` outside it (a negative margin asks
    /// for a point that far inside).
    pub fn contains_with_margin(&self, p: [f64; 3], margin: f64) -> bool {
        if !p.iter().all(|v| v.is_finite()) {
            return false;
        }
        let z_ok = p[2] >= -margin && p[2] <= self.depth_m() + margin;
        match self {
            Tank::Cylinder { radius_m, .. } => z_ok && p[0].hypot(p[1]) <= radius_m + margin,
            Tank::Box { size_m, .. } => {
                z_ok && p[0].abs() <= size_m[0] / 2.0 + margin && p[1].abs() <= size_m[1] / 2.0 + margin
            }
        }
    }

    /// Whether a fix at `p` is acceptable: inside the walls, allowing `margin_m` of slack for
    /// the solution's own error.
    pub fn admits_fix(&self, p: [f64; 3]) -> bool {
        self.contains_with_margin(p, self.margin_m())
    }
}

pub fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Rms distance of the points from their least-squares plane: the square root of the smallest
/// eigenvalue of their scatter matrix, per point. Zero for coplanar (or collinear) points; NaN when
/// the scatter overflows (coordinates of order 1e154 m or more).
pub fn rms_distance_from_best_plane(points: impl Iterator<Item = [f64; 3]> + Clone) -> f64 {
    let n = points.clone().count() as f64;
    let mean = points
        .clone()
        .fold(Vector3::zeros(), |sum, p| sum + Vector3::from(p) / n);
    let scatter = points.fold(Matrix3::zeros(), |sum, p| {
        let d = Vector3::from(p) - mean;
        sum + d * d.transpose()
    });
    // `symmetric_eigenvalues` iterates without a cap until it converges: NaN or infinity must not reach it.
    if !scatter.iter().all(|v| v.is_finite()) {
        return f64::NAN;
    }
    (scatter.symmetric_eigenvalues().min().max(0.0) / n).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rms_distance_from_best_plane_of_points_off_a_tilted_plane() {
        // The corners of a square in the plane through `c` with unit normal n = (1, 2, 2) / 3 (u, v
        // span it), alternately `h` above and below: that plane fits best, every point is h from it.
        let (c, n, u, v) = ([0.3, -1.2, 1.1], [1.0, 2.0, 2.0], [2.0, 1.0, -2.0], [-2.0, 2.0, -1.0]);
        let corners = |h: f64| {
            [(1.0, 1.0, 1.0), (1.0, -1.0, -1.0), (-1.0, 1.0, -1.0), (-1.0, -1.0, 1.0)].map(|(su, sv, sh)| {
                std::array::from_fn(|k| c[k] + (1.5 * su * u[k] + 1.5 * sv * v[k] + sh * h * n[k]) / 3.0)
            })
        };
        assert!((rms_distance_from_best_plane(corners(0.07).into_iter()) - 0.07).abs() < 1e-12);
        assert!(rms_distance_from_best_plane(corners(0.0).into_iter()) < 1e-7);
        let huge = [[1e200, 0.0, 0.0], [0.0, 1e200, 0.0], [0.0, 0.0, 1e200], [0.0; 3]];
        assert!(rms_distance_from_best_plane(huge.into_iter()).is_nan());
    }
}
