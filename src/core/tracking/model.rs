//! The filter's process and measurement models: what moves between cycles and how a pseudorange
//! or a depth sees the state.
//!
//! State (metres and seconds): position (3), velocity (3), clock offset c·(receiver − transmitter)
//! (m), its drift c·dx/dt (m/s), and this cycle's capture-timing error (m): white from cycle to
//! cycle, common to every pseudorange of one recording.

use nalgebra::{SMatrix, SVector, Vector3};

use super::TrackingSettings;

pub const STATES: usize = 9;
pub type State = SVector<f64, STATES>;
pub type Covariance = SMatrix<f64, STATES, STATES>;

pub const POSITION: usize = 0;
pub const VELOCITY: usize = 3;
pub const OFFSET: usize = 6;
pub const DRIFT: usize = 7;
pub const JITTER: usize = 8;

/// White frequency noise h0 (s) and random-walk frequency noise h_-2 (1/s) as the two-state clock
/// model's spectral densities: q1 = h0 / 2 (s), q2 = 2π² h_-2 (1/s).
fn clock_densities(settings: &TrackingSettings) -> (f64, f64) {
    let clock = &settings.clock;
    (
        clock.white_frequency_h0 / 2.0,
        2.0 * std::f64::consts::PI.powi(2) * clock.random_walk_frequency_h_minus2,
    )
}

/// Carries `state` and `covariance` over `elapsed_s`: constant velocity with white acceleration,
/// offset plus drift with the crystal's noise, and a fresh capture-timing error.
pub fn predict(settings: &TrackingSettings, elapsed_s: f64, state: &mut State, covariance: &mut Covariance) {
    let f = transition(elapsed_s);
    *state = f * *state;
    *covariance = f * *covariance * f.transpose() + process_noise(settings, elapsed_s);
}

/// The state transition over `t` seconds: position += velocity·t, offset += drift·t, the
/// capture-timing error forgotten (a new recording's is drawn by the process noise).
pub fn transition(t: f64) -> Covariance {
    let mut f = Covariance::identity();
    for axis in 0..3 {
        f[(POSITION + axis, VELOCITY + axis)] = t;
    }
    f[(OFFSET, DRIFT)] = t;
    f[(JITTER, JITTER)] = 0.0;
    f
}

/// Process noise over `t` seconds (m², m²/s, m²/s²).
pub fn process_noise(settings: &TrackingSettings, t: f64) -> Covariance {
    let mut q = Covariance::zeros();
    let (t2, t3) = (t * t, t * t * t);
    for axis in 0..3 {
        let density = if axis == 2 {
            settings.motion.vertical_acceleration_psd
        } else {
            settings.motion.horizontal_acceleration_psd
        };
        let (p, v) = (POSITION + axis, VELOCITY + axis);
        q[(p, p)] = density * t3 / 3.0;
        q[(p, v)] = density * t2 / 2.0;
        q[(v, p)] = density * t2 / 2.0;
        q[(v, v)] = density * t;
    }
    let (q1, q2) = clock_densities(settings);
    let c2 = settings.sound_speed_m_s.powi(2);
    q[(OFFSET, OFFSET)] = c2 * (q1 * t + q2 * t3 / 3.0);
    q[(OFFSET, DRIFT)] = c2 * q2 * t2 / 2.0;
    q[(DRIFT, OFFSET)] = c2 * q2 * t2 / 2.0;
    q[(DRIFT, DRIFT)] = c2 * q2 * t;
    q[(JITTER, JITTER)] = (settings.sound_speed_m_s * settings.clock.capture_jitter_s).powi(2);
    q
}

/// One scalar observation of the state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Observation {
    /// |X − S| + offset + jitter + the scheduled bias (m) from the speaker at `speaker_m`, plus
    /// the sample clock's error over the `recording_s` seconds from the recording's first sample
    /// to the arrival: the pseudorange was computed with the hinted rate (`hinted_drift_m_s`, as
    /// c × ppm × 1e-6), the recording ran at the drift's, so it is long by
    /// (drift − hinted) × recording_s.
    Pseudorange {
        speaker_m: [f64; 3],
        scheduled_bias_m: f64,
        recording_s: f64,
        hinted_drift_m_s: f64,
    },
    /// The receiver's z (m).
    Depth,
}

impl Observation {
    /// Predicted value at `state` and its Jacobian row.
    pub fn predict(&self, state: &State) -> (f64, State) {
        let mut row = State::zeros();
        match *self {
            Observation::Pseudorange {
                speaker_m,
                scheduled_bias_m,
                recording_s,
                hinted_drift_m_s,
            } => {
                let d = state.fixed_rows::<3>(POSITION) - Vector3::from(speaker_m);
                let range = d.norm();
                // At a speaker the direction is undefined; the clock columns keep the row useful.
                if range > 0.0 {
                    row.fixed_rows_mut::<3>(POSITION).copy_from(&(d / range));
                }
                row[OFFSET] = 1.0;
                row[JITTER] = 1.0;
                row[DRIFT] = recording_s;
                let rate_m = (state[DRIFT] - hinted_drift_m_s) * recording_s;
                (range + state[OFFSET] + state[JITTER] + scheduled_bias_m + rate_m, row)
            }
            Observation::Depth => {
                row[POSITION + 2] = 1.0;
                (state[POSITION + 2], row)
            }
        }
    }
}

/// The scalar update's covariance, Joseph form, P ← (I − k hᵀ) P (I − k hᵀ)ᵀ + σ² k kᵀ with
/// k = P h / (hᵀ P h + σ²), which stays positive definite where the short form P − k hᵀ P loses
/// it (a capture jitter of metres beside a clock drift of micrometres per second); returns k.
pub fn downdate(p: &mut Covariance, h: &State, sigma: f64) -> State {
    let ph = *p * h;
    let k = ph / (h.dot(&ph) + sigma * sigma);
    let a = Covariance::identity() - k * h.transpose();
    *p = a * *p * a.transpose() + k * (k.transpose() * (sigma * sigma));
    k
}
