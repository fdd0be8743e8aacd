//! Precision of a fix: dilutions of precision and error radii.
//!
//! Input: speaker positions and a receiver position (DOPs: geometry only, unit weights; a depth
//! counted at its weight relative to the pseudoranges), or a fit's
//! weighted covariance over (x, y, z, b) (m^2).
//! Output: a [`Dop`] (GDOP, PDOP, HDOP, VDOP, TDOP) and an [`ErrorEstimate`] (1-sigma per axis, the
//! radius of the 95 % horizontal circle, the 95 % vertical bound).

use nalgebra::{Matrix4, Vector3};
use serde::Serialize;

use super::normal_equations;

/// Quadrature points over a quarter turn for the horizontal 95 % radius (the integrand is smooth
/// and periodic, so the midpoint rule converges exponentially).
const RADIUS_QUADRATURE_POINTS: usize = 64;
/// Probability content of the reported error radii.
const ERROR_PROBABILITY: f64 = 0.95;
/// Two-sided 95 % point of the standard normal distribution.
const NORMAL_95: f64 = 1.959_963_984_540_054;

/// Dilutions of precision from G = (A^T A)^-1 with unit weights; the bias column is 1, so TDOP is
/// metres of bias per metre of range error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Dop {
    pub gdop: f64,
    pub pdop: f64,
    pub hdop: f64,
    pub vdop: f64,
    pub tdop: f64,
}

/// Position error implied by the weighted covariance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorEstimate {
    /// 1-sigma per axis (m).
    pub sigma_m: [f64; 3],
    /// Radius of the circle holding 95 % of the horizontal (x, y) Gaussian (m).
    pub horizontal_95_m: f64,
    /// 1.96 sigma_z (m).
    pub vertical_95_m: f64,
}

impl ErrorEstimate {
    /// From the weighted covariance (m^2) over (x, y, z, b).
    pub(super) fn from_covariance(c: &[[f64; 4]; 4]) -> Self {
        let sigma_m = [c[0][0].sqrt(), c[1][1].sqrt(), c[2][2].sqrt()];
        ErrorEstimate {
            sigma_m,
            horizontal_95_m: horizontal_radius_m(c[0][0], c[0][1], c[1][1], ERROR_PROBABILITY),
            vertical_95_m: NORMAL_95 * sigma_m[2],
        }
    }
}

/// DOPs of the speakers seen from `position` (geometry only). `None` when the geometry is singular,
/// a speaker sits at `position`, or a value is not finite.
pub fn dop_at(speakers: &[[f64; 3]], position: [f64; 3]) -> Option<Dop> {
    dops(speakers, position, None)
}

/// [`dop_at`] with a measured depth as one more row [0, 0, 1, 0] of weight `depth_weight`
/// (relative to a pseudorange's 1): so three speakers have DOPs too.
pub(super) fn dop_with_depth(speakers: &[[f64; 3]], position: [f64; 3], depth_weight: f64) -> Option<Dop> {
    dops(speakers, position, Some(depth_weight))
}

fn dops(speakers: &[[f64; 3]], position: [f64; 3], depth_weight: Option<f64>) -> Option<Dop> {
    let receiver = Vector3::from(position);
    let mut normal = Matrix4::zeros();
    for &s in speakers {
        let d = receiver - Vector3::from(s);
        let range = d.norm();
        if !(range > 0.0 && range.is_finite()) {
            return None;
        }
        let row = (d / range).push(1.0);
        normal += row * row.transpose();
    }
    if let Some(weight) = depth_weight {
        normal[(2, 2)] += weight;
    }
    let g = normal_equations::symmetric_inverse(&normal_equations::factor(&normal)?);
    Some(Dop {
        gdop: g.trace().sqrt(),
        pdop: (g[(0, 0)] + g[(1, 1)] + g[(2, 2)]).sqrt(),
        hdop: (g[(0, 0)] + g[(1, 1)]).sqrt(),
        vdop: g[(2, 2)].sqrt(),
        tdop: g[(3, 3)].sqrt(),
    })
}

/// Radius (m) of the circle about the mean that holds `probability` of a zero-mean 2D Gaussian
/// with covariance [[xx, xy], [xy, yy]], computed exactly (angular quadrature, then Newton's
/// method kept inside a bisection bracket).
pub fn horizontal_radius_m(xx: f64, xy: f64, yy: f64, probability: f64) -> f64 {
    let mean = (xx + yy) / 2.0;
    let half_gap = ((xx - yy) / 2.0).hypot(xy);
    let major = mean + half_gap;
    let minor = (mean - half_gap).max(0.0);
    if !(major > 0.0 && major.is_finite() && probability > 0.0 && probability < 1.0) {
        return 0.0;
    }
    // In whitened polar coordinates (rho, phi) the point lies at distance rho * s(phi), with
    // s^2 = major cos^2 + minor sin^2 and rho Rayleigh-distributed: P(|X| <= r) is the angular mean
    // of 1 - exp(-r^2 / (2 s^2)). s^2 has period pi and is even, so a quarter turn suffices.
    let mut s2 = [0.0f64; RADIUS_QUADRATURE_POINTS];
    let step = std::f64::consts::FRAC_PI_2 / RADIUS_QUADRATURE_POINTS as f64;
    for (k, v) in s2.iter_mut().enumerate() {
        let phi = (k as f64 + 0.5) * step;
        *v = major * phi.cos().powi(2) + minor * phi.sin().powi(2);
    }
    // The content at r and its derivative.
    let content = |r: f64| {
        let (mut total, mut slope) = (0.0, 0.0);
        for &v in &s2 {
            let e = (-r * r / (2.0 * v)).exp();
            total += 1.0 - e;
            slope += r / v * e;
        }
        let n = RADIUS_QUADRATURE_POINTS as f64;
        (total / n, slope / n)
    };
    // The circular case needs sqrt(-2 ln(1 - p)) sqrt(major), the most any ellipse needs.
    let mut low = 0.0;
    let mut high = (-2.0 * (1.0 - probability).ln()).sqrt() * major.sqrt() * 1.01;
    let mut r = high / 1.01;
    for _ in 0..100 {
        let (c, slope) = content(r);
        if c < probability {
            low = r;
        } else {
            high = r;
        }
        let newton = r - (c - probability) / slope;
        let next = if newton > low && newton < high {
            newton
        } else {
            0.5 * (low + high)
        };
        let settled = (next - r).abs() <= 1e-12 * r || high - low <= 1e-12 * high;
        r = next;
        if settled {
            break;
        }
    }
    r
}
