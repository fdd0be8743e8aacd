//! What the filter can buy, before any tuning: the steady-state covariance of a receiver held at
//! one point, found by iterating the filter's own covariance recursion (the discrete Riccati
//! equation) to its fixed point, beside the single fix's covariance and the bound a perfectly
//! known clock would give. docs/TRACKING.md tabulates it (`fishloc eval --track`).

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};

use super::model::{self, Covariance, State, DRIFT, JITTER, OFFSET, POSITION, VELOCITY};
use super::{TrackingSettings, PER_PPM};

/// Riccati iterations at most, and the relative change of the covariance that ends them.
const MAX_CYCLES: usize = 100_000;
const CONVERGED: f64 = 1e-10;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteadyState {
    /// Iterations to the fixed point.
    pub cycles: usize,
    /// 1-sigma per axis after a cycle's update (m).
    pub filtered_sigma_m: [f64; 3],
    /// 1-sigma per axis the prediction brings to a cycle (m).
    pub predicted_sigma_m: [f64; 3],
    pub clock_offset_sigma_m: f64,
    pub predicted_clock_offset_sigma_m: f64,
    pub drift_sigma_ppm: f64,
    /// A single fix's 1-sigma per axis, clock bias unknown (m).
    pub single_fix_sigma_m: [f64; 3],
    /// The bound: the clock bias known exactly, no motion model (m).
    pub clock_known_sigma_m: [f64; 3],
}

/// The steady state of a receiver at `receiver_m` hearing every speaker with `sigmas_m[i]`
/// (and a depth of that 1-sigma) every `interval_s`.
pub fn steady_state(
    settings: &TrackingSettings,
    receiver_m: [f64; 3],
    sigmas_m: &[f64],
    depth_sigma_m: Option<f64>,
    interval_s: f64,
) -> SteadyState {
    let receiver = Vector3::from(receiver_m);
    let c = settings.sound_speed_m_s;
    // Each row's drift column: the arrival's time after the transmission's start (the pre-roll
    // before it is common to every row, as the offset is).
    let rows: Vec<(Vector3<f64>, f64, f64)> = settings
        .speakers
        .iter()
        .zip(&settings.emission_s)
        .zip(sigmas_m)
        .map(|((&s, &emission_s), &sigma)| {
            let d = receiver - Vector3::from(s);
            (d.normalize(), d.norm() / c + emission_s, sigma)
        })
        .collect();
    let mut p = Covariance::zeros();
    for axis in 0..3 {
        p[(POSITION + axis, POSITION + axis)] = 1.0;
        p[(VELOCITY + axis, VELOCITY + axis)] = settings.initial_speed_sigma_m_s.powi(2);
    }
    p[(OFFSET, OFFSET)] = 1.0;
    p[(DRIFT, DRIFT)] = (c * settings.initial_drift_sigma_ppm * PER_PPM).powi(2);
    let mut state = State::zeros();
    let mut predicted = p;
    let mut cycles = MAX_CYCLES;
    for cycle in 1..=MAX_CYCLES {
        let previous = p;
        model::predict(settings, interval_s, &mut state, &mut p);
        predicted = p;
        for &(u, recording_s, sigma) in &rows {
            let mut h = State::zeros();
            h.fixed_rows_mut::<3>(POSITION).copy_from(&u);
            h[OFFSET] = 1.0;
            h[JITTER] = 1.0;
            h[DRIFT] = recording_s;
            downdate(&mut p, &h, sigma);
        }
        if let Some(sigma) = depth_sigma_m {
            downdate(&mut p, &State::from_fn(|i, _| f64::from(u8::from(i == 2))), sigma);
        }
        if (p - previous).abs().max() <= CONVERGED * p.abs().max() {
            cycles = cycle;
            break;
        }
    }
    let sigma = |m: &Covariance, i: usize| m[(i, i)].max(0.0).sqrt();
    let geometry: Vec<(Vector3<f64>, f64)> = rows.iter().map(|&(u, _, sigma)| (u, sigma)).collect();
    SteadyState {
        cycles,
        filtered_sigma_m: [0, 1, 2].map(|i| sigma(&p, POSITION + i)),
        predicted_sigma_m: [0, 1, 2].map(|i| sigma(&predicted, POSITION + i)),
        clock_offset_sigma_m: sigma(&p, OFFSET),
        predicted_clock_offset_sigma_m: sigma(&predicted, OFFSET),
        drift_sigma_ppm: sigma(&p, DRIFT) / (c * PER_PPM),
        single_fix_sigma_m: single_fix_sigma(&geometry, depth_sigma_m),
        clock_known_sigma_m: clock_known_sigma(&geometry, depth_sigma_m),
    }
}

fn downdate(p: &mut Covariance, h: &State, sigma: f64) {
    model::downdate(p, h, sigma);
}

fn single_fix_sigma(rows: &[(Vector3<f64>, f64)], depth_sigma_m: Option<f64>) -> [f64; 3] {
    let mut normal = Matrix4::zeros();
    for &(u, sigma) in rows {
        let a = Vector4::new(u[0], u[1], u[2], 1.0);
        normal += a * a.transpose() / (sigma * sigma);
    }
    if let Some(sigma) = depth_sigma_m {
        normal[(2, 2)] += 1.0 / (sigma * sigma);
    }
    let inverse = normal.try_inverse().unwrap_or(Matrix4::from_element(f64::INFINITY));
    [0, 1, 2].map(|i| inverse[(i, i)].max(0.0).sqrt())
}

fn clock_known_sigma(rows: &[(Vector3<f64>, f64)], depth_sigma_m: Option<f64>) -> [f64; 3] {
    let mut normal = Matrix3::zeros();
    for &(u, sigma) in rows {
        normal += u * u.transpose() / (sigma * sigma);
    }
    if let Some(sigma) = depth_sigma_m {
        normal[(2, 2)] += 1.0 / (sigma * sigma);
    }
    let inverse = normal.try_inverse().unwrap_or(Matrix3::from_element(f64::INFINITY));
    [0, 1, 2].map(|i| inverse[(i, i)].max(0.0).sqrt())
}
