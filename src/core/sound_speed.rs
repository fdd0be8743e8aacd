//! The sound speed a recording is located at, where it came from, and what the fix itself says
//! of it.
//!
//! Input: the configured speed, and per cycle the depth sensor's [`DepthFix`] (its temperature
//! through [`crate::core::depth::sound_speed_m_s`], UNESCO / Chen–Millero, with the configured
//! salinity). Output: a [`SoundSpeed`] (the value, configured or from the sensor's temperature,
//! and the temperature read), and after a fix with five or more observations a
//! [`SoundSpeedCheck`]: the speed the pseudoranges imply when the range scale is a free unknown,
//! its 1-sigma and whether the speed used lies within the solver's test bound of it.
//!
//! Why the check is weak: a wrong speed scales every range by the same factor, and the common
//! part of that goes into the clock bias; only the ranges' spread (a few metres in the tank)
//! shows it, and with the speakers ringing the receiver that spread is nearly what the position
//! explains. With six speakers on the wall at 3 cm sigmas the implied speed's 1-sigma is
//! ~280 m/s (docs/TRACKING.md §6): the record says so, and the check flags only what lies beyond
//! it, never the 0.2 % per °C the temperature corrects. A disagreement is reported, never
//! applied.

use nalgebra::{SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

use crate::core::depth::DepthFix;
use crate::core::solution::{chi_square_quantile_upper, DepthMeasurement, Measurement, Solution, SolverSettings};

/// Where a cycle's sound speed came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SoundSpeedSource {
    /// `sound_speed_m_s` of the configuration: no temperature was read.
    Configured,
    /// A measured water temperature (the depth sensor's, or `locate --water-temp-c`) and the
    /// configured salinity.
    WaterTemperature,
    /// The configured speed, because the temperature read lies outside the equation's 0-40 °C
    /// (or is not a number).
    TemperatureRejected,
}

/// The sound speed a recording is located at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoundSpeed {
    pub m_s: f64,
    pub source: SoundSpeedSource,
    /// The water temperature this cycle (°C), also when it could not set the speed.
    pub temperature_c: Option<f64>,
}

/// A speed that is not a positive finite number.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("sound speed {0} m/s: it must be a positive finite number")]
pub struct InvalidSoundSpeed(pub f64);

impl SoundSpeed {
    /// The configured speed, no sensor.
    pub fn configured(m_s: f64) -> SoundSpeed {
        SoundSpeed {
            m_s,
            source: SoundSpeedSource::Configured,
            temperature_c: None,
        }
    }

    /// The sensor's: the speed at its temperature when that lies within the equation's range,
    /// else `configured_m_s` (the temperature kept, so the record shows why).
    pub fn from_depth(configured_m_s: f64, fix: &DepthFix) -> SoundSpeed {
        match fix.sound_speed_m_s {
            Some(m_s) => SoundSpeed {
                m_s,
                source: SoundSpeedSource::WaterTemperature,
                temperature_c: Some(fix.temperature_c),
            },
            None => SoundSpeed {
                m_s: configured_m_s,
                source: SoundSpeedSource::TemperatureRejected,
                temperature_c: Some(fix.temperature_c),
            },
        }
    }

    pub fn validate(&self) -> Result<(), InvalidSoundSpeed> {
        if self.m_s.is_finite() && self.m_s > 0.0 {
            Ok(())
        } else {
            Err(InvalidSoundSpeed(self.m_s))
        }
    }
}

/// What the pseudoranges of one fix say of the sound speed they were computed with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SoundSpeedCheck {
    /// The speed the fit implies with the range scale free (m/s), and its 1-sigma.
    pub implied_m_s: f64,
    pub sigma_m_s: f64,
    /// Whether the speed used lies within the bound of the solver's false-alarm probability
    /// (`solver.false_alarm_probability`, two-sided) of the implied one.
    pub agrees: bool,
}

/// Unknowns of the scale fit: x, y, z, b, the range scale q = c_used / c_true, and the
/// sample-clock error (ppm, around the hinted one).
const UNKNOWNS: usize = 6;
type Matrix6 = SMatrix<f64, UNKNOWNS, UNKNOWNS>;
type Vector6 = SVector<f64, UNKNOWNS>;
/// Gauss-Newton passes from the fix (the fix is the optimum at q = 1, so a pass or two suffice).
const PASSES: usize = 4;
/// A ratio known to better than this prior (ppm) is taken as exact: a stiff row rather than a
/// dimension less.
const EXACT_RATIO_SIGMA_PPM: f64 = 1e-3;
/// Observations needed besides the extra unknown: as the residual test, five or more.
const MIN_OBSERVATIONS: usize = 5;
const PER_PPM: f64 = 1e-6;

/// The scale check of `fix`, solved from `measurements` (those `fix.used` marks) and `depth` at
/// the speed `used_m_s`; `None` with fewer than five observations or a singular fit.
/// Model: P_i = q·R_i + b + (R_i + E_i)·(d − d_hinted)·1e-6, R_i = |X − S_i|, E_i the
/// sample-clock model's emission term, d with the solver's prior; the implied speed is
/// `used_m_s / q`.
pub fn check(
    settings: &SolverSettings,
    measurements: &[Measurement],
    depth: Option<&DepthMeasurement>,
    fix: &Solution,
    used_m_s: f64,
) -> Option<SoundSpeedCheck> {
    let used = || measurements.iter().zip(&fix.used).filter(|(_, &u)| u).map(|(m, _)| m);
    let observations = used().count() + usize::from(depth.is_some());
    if observations < MIN_OBSERVATIONS {
        return None;
    }
    let (emission_m, ratio_sigma_ppm, fitted_ppm) = match (&settings.sample_clock, fix.sample_clock) {
        (Some(m), Some(fitted)) if m.prior_sigma_ppm > 0.0 => {
            (Some(&m.emission_m), m.prior_sigma_ppm, fitted.ppm - m.assumed_ppm)
        }
        _ => (None, EXACT_RATIO_SIGMA_PPM, 0.0),
    };
    let mut x = Vector6::new(
        fix.position_m[0],
        fix.position_m[1],
        fix.position_m[2],
        fix.clock_bias_m,
        1.0,
        fitted_ppm,
    );
    let mut normal = Matrix6::zeros();
    for _ in 0..PASSES {
        normal = Matrix6::zeros();
        let mut rhs = Vector6::zeros();
        let position = Vector3::new(x[0], x[1], x[2]);
        for m in used() {
            let d = position - Vector3::from(*settings.speakers.get(m.speaker)?);
            let range = d.norm();
            if range <= 0.0 {
                return None;
            }
            let stretch = range + emission_m.and_then(|e| e.get(m.speaker)).copied().unwrap_or(0.0);
            let unit = d / range * (x[4] + x[5] * PER_PPM);
            let row = Vector6::new(unit[0], unit[1], unit[2], 1.0, range, stretch * PER_PPM);
            let predicted = x[4] * range + x[3] + stretch * x[5] * PER_PPM;
            let weight = m.sigma_m.powi(-2);
            normal += row * row.transpose() * weight;
            rhs += row * ((m.pseudorange_m - predicted) * weight);
        }
        if let Some(depth) = depth {
            let weight = depth.sigma_m.powi(-2);
            normal[(2, 2)] += weight;
            rhs[2] += (depth.z_m - x[2]) * weight;
        }
        let prior = ratio_sigma_ppm.powi(-2);
        normal[(5, 5)] += prior;
        rhs[5] -= x[5] * prior;
        let step = normal.cholesky()?.solve(&rhs);
        x += step;
        if !x.iter().all(|v| v.is_finite()) {
            return None;
        }
    }
    let q = x[4];
    let q_sigma = normal.cholesky()?.inverse()[(4, 4)].max(0.0).sqrt();
    if !(q > 0.0 && q_sigma.is_finite()) {
        return None;
    }
    let implied_m_s = used_m_s / q;
    let sigma_m_s = used_m_s * q_sigma / (q * q);
    let bound = chi_square_quantile_upper(settings.false_alarm_probability, 1).sqrt();
    Some(SoundSpeedCheck {
        implied_m_s,
        sigma_m_s,
        agrees: (q - 1.0).abs() <= bound * q_sigma,
    })
}
