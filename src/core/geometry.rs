//! Geometry of the rig: the water volume ([`Tank`]) and distances between points.
//!
//! Input: positions in the tank frame (metres; origin at the centre of the floor, z up).
//! Output: containment tests, distances, and how far a set of points is from being coplanar.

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

    /// Whether `p` lies inside the tank by at least `margin` (a negative margin admits points
    /// just outside).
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
/// eigenvalue of their scatter matrix, per point. Zero for coplanar (or collinear) points.
pub fn rms_distance_from_best_plane(points: impl Iterator<Item = [f64; 3]> + Clone) -> f64 {
    let n = points.clone().count() as f64;
    let mut mean = [0.0; 3];
    for p in points.clone() {
        for k in 0..3 {
            mean[k] += p[k] / n;
        }
    }
    let mut m = [[0.0; 3]; 3];
    for p in points {
        let d = [p[0] - mean[0], p[1] - mean[1], p[2] - mean[2]];
        for r in 0..3 {
            for c in 0..3 {
                m[r][c] += d[r] * d[c];
            }
        }
    }
    (smallest_symmetric_eigenvalue(m).max(0.0) / n).sqrt()
}

/// Smallest eigenvalue of a symmetric 3x3 matrix (closed form, trigonometric).
fn smallest_symmetric_eigenvalue(m: [[f64; 3]; 3]) -> f64 {
    let p1 = m[0][1].powi(2) + m[0][2].powi(2) + m[1][2].powi(2);
    let q = (m[0][0] + m[1][1] + m[2][2]) / 3.0;
    if p1 == 0.0 {
        return m[0][0].min(m[1][1]).min(m[2][2]);
    }
    let p2 = (m[0][0] - q).powi(2) + (m[1][1] - q).powi(2) + (m[2][2] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    let mut b = m;
    for (i, row) in b.iter_mut().enumerate() {
        for v in row.iter_mut() {
            *v /= p;
        }
        row[i] -= q / p;
    }
    let det = b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1]) - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
        + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0]);
    let phi = (det / 2.0).clamp(-1.0, 1.0).acos() / 3.0;
    q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos()
}
