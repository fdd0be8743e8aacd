//! Propagation: the image-source model of the tank — every path from a speaker to the receiver.
//!
//! Input: the configured [`Tank`], a source and a receiver position (m, both inside the tank).
//! Output: [`Path`]s, direct first: length and a nominal pressure gain. The simulator renders
//! them; the arrivals refinement ([`crate::core::refine`]) uses only their lengths, to predict where
//! each chirp's reflections fall behind its direct path.
//!
//! Paths: the direct one (gain 1/R); the surface image (z = depth, coefficient
//! [`SURFACE_REFLECTION`]), the floor image (z = 0, [`FLOOR_REFLECTION`]), the second-order
//! surface-floor and floor-surface images; the wall ([`WALL_REFLECTION`]): exact plane images of
//! a box's four walls, or for a cylinder every specular point on the circle (the stationary
//! points of the horizontal path length over the wall angle, bracketed on a grid and refined by
//! golden-section search), unfolded vertically; and the surface image of each wall path. An
//! image path's gain is the product of its coefficients over its length. Wall focusing of a
//! concave cylinder and higher orders are not modelled. Nothing here allocates: paths go into
//! the caller's buffer.

use crate::core::geometry::{distance, Tank};

/// Pressure reflection coefficient of the water surface (soft boundary: inverts the wave).
pub const SURFACE_REFLECTION: f64 = -0.9;
/// Reflection coefficient of the tank floor.
pub const FLOOR_REFLECTION: f64 = 0.5;
/// Reflection coefficient of the tank wall.
pub const WALL_REFLECTION: f64 = 0.6;
/// Wall angles sampled to bracket the specular points on a cylinder wall.
const WALL_ANGLE_STEPS: usize = 720;
/// Specular points closer than this on the wall are one reflection.
const WALL_CLUSTER_RAD: f64 = 0.5;
/// Golden-section iterations refining each specular point: the bracket (two grid steps)
/// shrinks below 2e-7 rad, and the length is stationary there, so its error is ~R·δ² < 1e-12 m.
const WALL_REFINE_ITERATIONS: usize = 24;
/// Specular points kept on a cylinder wall: a point inside a circle sees at most four.
const MAX_WALL_POINTS: usize = 8;

/// How a propagation path bounces, in order from the source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PathKind {
    Direct,
    Surface,
    Floor,
    /// Surface first, then floor.
    SurfaceFloor,
    /// Floor first, then surface.
    FloorSurface,
    Wall,
    /// The surface image of a wall path.
    WallSurface,
}

/// One propagation path from a speaker to the receiver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Path {
    pub length_m: f64,
    /// Pressure gain: the product of the reflection coefficients over the length.
    pub gain: f64,
    pub kind: PathKind,
}

/// Every path from `source_m` to `receiver_m` into `out` (cleared first; just the direct one
/// without multipath), direct first.
pub fn paths(tank: &Tank, source_m: [f64; 3], receiver_m: [f64; 3], multipath: bool, out: &mut Vec<Path>) {
    out.clear();
    let direct = distance(source_m, receiver_m);
    out.push(Path {
        length_m: direct,
        gain: 1.0 / direct,
        kind: PathKind::Direct,
    });
    if !multipath {
        return;
    }
    let depth = tank.depth_m();
    let (zs, zr) = (source_m[2], receiver_m[2]);
    // Plain square roots, not `hypot` (a slow libm call): tank distances neither overflow nor
    // underflow.
    let (dx, dy) = (source_m[0] - receiver_m[0], source_m[1] - receiver_m[1]);
    let horizontal = (dx * dx + dy * dy).sqrt();
    let mut push = |kind, horizontal: f64, source_image_z: f64, coefficient: f64| {
        let dz = source_image_z - zr;
        let length_m = (horizontal * horizontal + dz * dz).sqrt();
        out.push(Path {
            length_m,
            gain: coefficient / length_m,
            kind,
        });
    };
    let surface_z = 2.0 * depth - zs;
    let floor_z = -zs;
    push(PathKind::Surface, horizontal, surface_z, SURFACE_REFLECTION);
    push(PathKind::Floor, horizontal, floor_z, FLOOR_REFLECTION);
    // Surface then floor: the floor image of the surface image, and vice versa.
    let bounce = SURFACE_REFLECTION * FLOOR_REFLECTION;
    push(PathKind::SurfaceFloor, horizontal, -surface_z, bounce);
    push(PathKind::FloorSurface, horizontal, 2.0 * depth - floor_z, bounce);
    let s = [source_m[0], source_m[1]];
    let r = [receiver_m[0], receiver_m[1]];
    let mut walls = [0.0; MAX_WALL_POINTS];
    let count = wall_horizontal_lengths(tank, s, r, &mut walls);
    for &wall in &walls[..count] {
        push(PathKind::Wall, wall, zs, WALL_REFLECTION);
        push(
            PathKind::WallSurface,
            wall,
            surface_z,
            WALL_REFLECTION * SURFACE_REFLECTION,
        );
    }
}

/// Horizontal length of each single wall bounce from `s` to `r` (both in the x-y plane) into
/// `out`; returns how many.
fn wall_horizontal_lengths(tank: &Tank, s: [f64; 2], r: [f64; 2], out: &mut [f64; MAX_WALL_POINTS]) -> usize {
    match tank {
        Tank::Box { size_m, .. } => {
            let (hx, hy) = (size_m[0] / 2.0, size_m[1] / 2.0);
            let images = [
                [2.0 * hx - s[0], s[1]],
                [-2.0 * hx - s[0], s[1]],
                [s[0], 2.0 * hy - s[1]],
                [s[0], -2.0 * hy - s[1]],
            ];
            for (slot, i) in out.iter_mut().zip(&images) {
                let (dx, dy) = (i[0] - r[0], i[1] - r[1]);
                *slot = (dx * dx + dy * dy).sqrt();
            }
            images.len()
        }
        Tank::Cylinder { radius_m, .. } => cylinder_specular_lengths(*radius_m, s, r, out),
    }
}

/// Unfolded horizontal length of every specular reflection from `s` to `r` off a circle of
/// `radius` centred on the origin, into `out`; returns how many: the stationary points of
/// |s - W| + |W - r| over the wall point W, bracketed on a grid of angles and refined by
/// golden-section search.
fn cylinder_specular_lengths(radius: f64, s: [f64; 2], r: [f64; 2], out: &mut [f64; MAX_WALL_POINTS]) -> usize {
    let via = |cos: f64, sin: f64| {
        let w = [radius * cos, radius * sin];
        let to_source = (s[0] - w[0]) * (s[0] - w[0]) + (s[1] - w[1]) * (s[1] - w[1]);
        let to_receiver = (w[0] - r[0]) * (w[0] - r[0]) + (w[1] - r[1]) * (w[1] - r[1]);
        to_source.sqrt() + to_receiver.sqrt()
    };
    let length = |theta: f64| {
        let (sin, cos) = theta.sin_cos();
        via(cos, sin)
    };
    let step = std::f64::consts::TAU / WALL_ANGLE_STEPS as f64;
    // The grid's lengths in one pass over the unit circle's table (no sin_cos; it vectorises).
    let mut grid = [0.0; WALL_ANGLE_STEPS];
    for (g, &(cos, sin)) in grid.iter_mut().zip(unit_circle()) {
        *g = via(cos, sin);
    }
    let mut angles = [0.0; MAX_WALL_POINTS];
    let mut count = 0;
    let (mut prev, mut here) = (grid[WALL_ANGLE_STEPS - 1], grid[0]);
    for i in 0..WALL_ANGLE_STEPS {
        let next = grid[(i + 1) % WALL_ANGLE_STEPS];
        let sign = if here < prev && here <= next {
            Some(1.0)
        } else if here > prev && here >= next {
            Some(-1.0)
        } else {
            None
        };
        (prev, here) = (here, next);
        let Some(sign) = sign else {
            continue;
        };
        let theta = golden_section_min(|t| sign * length(t), (i as f64 - 1.0) * step, (i as f64 + 1.0) * step);
        // Near a caustic (source and receiver close to one diameter) the far wall gives a
        // cluster of stationary points a fraction of a millimetre apart in length: one focused
        // reflection, not several to add up.
        let angle = |a: f64, b: f64| {
            (a - b)
                .rem_euclid(std::f64::consts::TAU)
                .min((b - a).rem_euclid(std::f64::consts::TAU))
        };
        if count < MAX_WALL_POINTS && !angles[..count].iter().any(|&t| angle(t, theta) < WALL_CLUSTER_RAD) {
            angles[count] = theta;
            count += 1;
        }
    }
    for (slot, &theta) in out.iter_mut().zip(&angles[..count]) {
        *slot = length(theta);
    }
    count
}

/// (cos θ, sin θ) at the [`WALL_ANGLE_STEPS`] grid angles, computed once.
fn unit_circle() -> &'static [(f64, f64); WALL_ANGLE_STEPS] {
    static TABLE: std::sync::OnceLock<[(f64, f64); WALL_ANGLE_STEPS]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let step = std::f64::consts::TAU / WALL_ANGLE_STEPS as f64;
        std::array::from_fn(|i| {
            let (sin, cos) = (i as f64 * step).sin_cos();
            (cos, sin)
        })
    })
}

/// The minimiser of a unimodal `f` on [a, b].
fn golden_section_min(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = b - ratio * (b - a);
    let mut d = a + ratio * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..WALL_REFINE_ITERATIONS {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - ratio * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + ratio * (b - a);
            fd = f(d);
        }
    }
    0.5 * (a + b)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lengths(tank: &Tank, a: [f64; 3], b: [f64; 3]) -> Vec<f64> {
        let mut out = Vec::new();
        paths(tank, a, b, true, &mut out);
        let mut l: Vec<f64> = out.iter().map(|p| p.length_m).collect();
        l.sort_by(f64::total_cmp);
        l
    }

    #[test]
    fn paths_are_reciprocal_and_no_shorter_than_the_direct_one() {
        let cylinder = crate::config::Config::default().tank;
        let a = [-2.42, 2.42, 2.0];
        for b in [[0.77, -0.77, 1.87], [-1.1, -2.05, 1.23], [2.45, 0.42, 2.36]] {
            let (ab, ba) = (lengths(&cylinder, a, b), lengths(&cylinder, b, a));
            assert_eq!(ab.len(), ba.len());
            for (x, y) in ab.iter().zip(&ba) {
                assert!((x - y).abs() < 1e-6, "{ab:?} vs {ba:?}");
            }
            assert!((ab[0] - distance(a, b)).abs() < 1e-12);
            // A point inside a circle sees at least two specular wall points.
            assert!(ab.len() >= 5 + 2 * 2, "{ab:?}");
        }
    }

    #[test]
    fn the_buffer_is_reused_and_multipath_off_leaves_the_direct_path() {
        let tank = crate::config::Config::default().tank;
        let mut out = Vec::new();
        paths(&tank, [0.0, 0.0, 1.0], [1.0, 0.0, 1.0], true, &mut out);
        let capacity = out.capacity();
        paths(&tank, [0.0, 0.0, 1.0], [1.0, 0.0, 1.0], false, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].kind, PathKind::Direct);
        assert_eq!(out.capacity(), capacity);
    }
}
