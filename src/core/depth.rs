//! A pressure sensor's reading → the microphone's z and the speed of sound there.
//!
//! Input: absolute pressure (Pa) and water temperature (°C) from the depth sensor edge
//! (`crate::robot::depth`), and a [`WaterColumn`]: the water's density and salinity, the
//! pressure at the water surface, the surface's z and where the sensor sits relative to the
//! microphone. Output: a [`DepthFix`]. Hydrostatics: depth = (p − p_surface) / (ρ g), taken as
//! linear (the density of water changes by 0.001 % per metre of depth: 0.03 mm over the tank).
//! The z's 1-sigma combines one reading's noise, the surface pressure's own error and the
//! density's; it leaves out the air's pressure drifting after the surface was taken (1 hPa,
//! a few hours of ordinary weather, is 1 cm of water).
//! The sound speed is UNESCO's equation (Chen and Millero 1977) with Wong and Zhu's (1995)
//! ITS-90 coefficients, valid for 0–40 °C, salinity 0–40 ppt and 0–1000 bar, fresh water
//! included (Mackenzie's 1981 nine-term equation holds only for 25–40 ppt).

/// Standard gravity (m/s²). The local value differs by up to 0.3 % (0.7 cm over 2.7 m).
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

/// Pascals per bar: the sound speed equation takes the water's own (gauge) pressure in bar.
const PA_PER_BAR: f64 = 1e5;

/// What turns a pressure into a z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WaterColumn {
    pub density_kg_m3: f64,
    /// Practical salinity (ppt, PSU): 0 for fresh water, ~35 for the sea.
    pub salinity_ppt: f64,
    /// Absolute pressure at the water surface (Pa): the air's, taken at start or configured.
    pub surface_pressure_pa: f64,
    /// 1-sigma error of `surface_pressure_pa` (Pa).
    pub surface_pressure_sigma_pa: f64,
    /// 1-sigma noise of one reading's pressure (Pa).
    pub reading_sigma_pa: f64,
    /// 1-sigma relative error of `density_kg_m3`.
    pub density_relative_sigma: f64,
    /// z of the water surface (m; the tank's depth with the origin on its floor).
    pub surface_z_m: f64,
    /// How far the sensor's port sits above the microphone (m; negative below it).
    pub sensor_above_microphone_m: f64,
}

/// One reading turned into the microphone's z and the sound speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthFix {
    /// Depth of the sensor below the surface (m).
    pub sensor_depth_m: f64,
    /// z of the microphone (m, tank frame).
    pub microphone_z_m: f64,
    /// 1-sigma error of `microphone_z_m` (m).
    pub microphone_z_sigma_m: f64,
    pub temperature_c: f64,
    /// The sound speed there; `None` when the temperature is outside the equation's range (or
    /// not a number): a sensor in air on a hot dock, a fault.
    pub sound_speed_m_s: Option<f64>,
}

impl WaterColumn {
    /// Depth of the sensor below the surface for an absolute `pressure_pa`.
    pub fn sensor_depth_m(&self, pressure_pa: f64) -> f64 {
        (pressure_pa - self.surface_pressure_pa) / (self.density_kg_m3 * STANDARD_GRAVITY_M_S2)
    }

    /// z of the microphone for an absolute `pressure_pa`.
    pub fn microphone_z_m(&self, pressure_pa: f64) -> f64 {
        self.surface_z_m - self.sensor_depth_m(pressure_pa) - self.sensor_above_microphone_m
    }

    /// The absolute pressure the sensor reads with the microphone at `microphone_z_m`: the
    /// inverse of [`WaterColumn::microphone_z_m`].
    pub fn pressure_pa_at(&self, microphone_z_m: f64) -> f64 {
        let sensor_depth_m = self.surface_z_m - microphone_z_m - self.sensor_above_microphone_m;
        self.surface_pressure_pa + sensor_depth_m * self.density_kg_m3 * STANDARD_GRAVITY_M_S2
    }

    /// The microphone's z and the sound speed from the mean of `readings` readings (1 for one
    /// reading; the noise of the mean is the reading's over √readings). The water's own
    /// pressure (never below 0: a sensor above the surface reads the air's) enters the sound
    /// speed.
    pub fn fix(&self, pressure_pa: f64, temperature_c: f64, readings: usize) -> DepthFix {
        let gauge_bar = ((pressure_pa - self.surface_pressure_pa) / PA_PER_BAR).max(0.0);
        let sensor_depth_m = self.sensor_depth_m(pressure_pa);
        let pressure_sigma_pa =
            (self.reading_sigma_pa.powi(2) / readings.max(1) as f64 + self.surface_pressure_sigma_pa.powi(2)).sqrt();
        let microphone_z_sigma_m = (pressure_sigma_pa / (self.density_kg_m3 * STANDARD_GRAVITY_M_S2))
            .hypot(sensor_depth_m * self.density_relative_sigma);
        DepthFix {
            sensor_depth_m,
            microphone_z_m: self.microphone_z_m(pressure_pa),
            microphone_z_sigma_m,
            temperature_c,
            sound_speed_m_s: sound_speed_in_range_m_s(temperature_c, self.salinity_ppt, gauge_bar),
        }
    }
}

/// The surface pressure measured at start from the readings taken there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceEstimate {
    /// Their mean (Pa). Mean, not median: the readings' noise is Gaussian and they are few.
    pub pressure_pa: f64,
    /// Their sample standard deviation (Pa): one reading's noise; `None` from one reading.
    pub reading_sigma_pa: Option<f64>,
    /// 1-sigma error of the mean (Pa): `reading_sigma_pa` / √n, or `None`.
    pub mean_sigma_pa: Option<f64>,
}

/// The surface pressure from the readings taken at the surface (the robot there before a
/// dive); `None` without readings.
pub fn surface_estimate(readings_pa: &[f64]) -> Option<SurfaceEstimate> {
    let n = readings_pa.len() as f64;
    let mean = readings_pa.iter().sum::<f64>() / n;
    let reading_sigma_pa = (readings_pa.len() >= 2)
        .then(|| (readings_pa.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt());
    (!readings_pa.is_empty()).then_some(SurfaceEstimate {
        pressure_pa: mean,
        reading_sigma_pa,
        mean_sigma_pa: reading_sigma_pa.map(|s| s / n.sqrt()),
    })
}

/// The temperatures (°C) the sound speed equation holds for.
pub const SOUND_SPEED_TEMPERATURE_RANGE_C: std::ops::RangeInclusive<f64> = 0.0..=40.0;
/// ... the salinities (ppt) and gauge pressures (bar).
const SOUND_SPEED_SALINITY_RANGE_PPT: std::ops::RangeInclusive<f64> = 0.0..=40.0;
const SOUND_SPEED_PRESSURE_RANGE_BAR: std::ops::RangeInclusive<f64> = 0.0..=1000.0;

/// [`sound_speed_m_s`] where the equation holds; `None` outside its range or for NaN.
pub fn sound_speed_in_range_m_s(temperature_c: f64, salinity_ppt: f64, gauge_pressure_bar: f64) -> Option<f64> {
    (SOUND_SPEED_TEMPERATURE_RANGE_C.contains(&temperature_c)
        && SOUND_SPEED_SALINITY_RANGE_PPT.contains(&salinity_ppt)
        && SOUND_SPEED_PRESSURE_RANGE_BAR.contains(&gauge_pressure_bar))
    .then(|| sound_speed_m_s(temperature_c, salinity_ppt, gauge_pressure_bar))
}

/// Evaluates Σ coefficients[i] · x^i (Horner).
fn polynomial(x: f64, coefficients: &[f64]) -> f64 {
    coefficients.iter().rev().fold(0.0, |acc, c| acc * x + c)
}

/// Speed of sound in water (m/s): UNESCO (Chen and Millero 1977) with the ITS-90 coefficients
/// of Wong and Zhu (1995), J. Acoust. Soc. Am. 97(3), 1732–1736, as tabled by NPL's technical
/// guide "Speed of sound in sea-water". `temperature_c` on ITS-90, `salinity_ppt` practical
/// salinity, `gauge_pressure_bar` the water's pressure (0 at the surface). Valid for 0–40 °C,
/// 0–40 ppt and 0–1000 bar.
pub fn sound_speed_m_s(temperature_c: f64, salinity_ppt: f64, gauge_pressure_bar: f64) -> f64 {
    let (t, s, p) = (temperature_c, salinity_ppt, gauge_pressure_bar);
    let cw = polynomial(
        p,
        &[
            polynomial(t, &[1402.388, 5.03830, -5.81090e-2, 3.3432e-4, -1.47797e-6, 3.1419e-9]),
            polynomial(t, &[0.153563, 6.8999e-4, -8.1829e-6, 1.3632e-7, -6.1260e-10]),
            polynomial(t, &[3.1260e-5, -1.7111e-6, 2.5986e-8, -2.5353e-10, 1.0415e-12]),
            polynomial(t, &[-9.7729e-9, 3.8513e-10, -2.3654e-12]),
        ],
    );
    let a = polynomial(
        p,
        &[
            polynomial(t, &[1.389, -1.262e-2, 7.166e-5, 2.008e-6, -3.21e-8]),
            polynomial(t, &[9.4742e-5, -1.2583e-5, -6.4928e-8, 1.0515e-8, -2.0142e-10]),
            polynomial(t, &[-3.9064e-7, 9.1061e-9, -1.6009e-10, 7.994e-12]),
            polynomial(t, &[1.100e-10, 6.651e-12, -3.391e-13]),
        ],
    );
    let b = -1.922e-2 - 4.42e-5 * t + (7.3637e-5 + 1.7950e-7 * t) * p;
    let d = 1.727e-3 - 7.9836e-6 * p;
    cw + a * s + b * s.max(0.0).powf(1.5) + d * s * s
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRESH: WaterColumn = WaterColumn {
        density_kg_m3: 998.0,
        salinity_ppt: 0.0,
        surface_pressure_pa: 101_325.0,
        surface_pressure_sigma_pa: 3.0,
        reading_sigma_pa: 30.0,
        density_relative_sigma: 0.0025,
        surface_z_m: 2.7,
        sensor_above_microphone_m: 0.05,
    };

    /// UNESCO's check value (Fofonoff and Millard 1983, UNESCO Tech. Pap. Mar. Sci. 44, p. 49):
    /// S = 40, T68 = 40 °C, 10 000 dbar → 1731.995 m/s. Wong and Zhu's coefficients take
    /// ITS-90 (T90 = T68 / 1.00024) and reproduce the original to their rounding.
    #[test]
    fn unesco_check_value() {
        let c = sound_speed_m_s(40.0 / 1.00024, 40.0, 1000.0);
        assert!((c - 1731.995).abs() < 0.02, "{c}");
    }

    /// Pure water at 20 °C and 1 atm: 1482.3 m/s (Del Grosso and Mader 1972: 1482.343 m/s;
    /// Bilaniuk and Wong 1993: 1482.33 m/s).
    #[test]
    fn pure_water_at_20_c() {
        let c = sound_speed_m_s(20.0, 0.0, 0.0);
        assert!((c - 1482.34).abs() < 0.05, "{c}");
        // About 3 m/s per °C there, as the issue says; sea water is faster.
        let per_degree = sound_speed_m_s(21.0, 0.0, 0.0) - c;
        assert!((2.9..3.1).contains(&per_degree), "{per_degree}");
        assert!(sound_speed_m_s(20.0, 35.0, 0.0) > c + 30.0);
    }

    #[test]
    fn pressure_to_z_and_back() {
        // 1 m of fresh water: ρ g = 9787 Pa.
        let p = FRESH.surface_pressure_pa + 998.0 * STANDARD_GRAVITY_M_S2;
        assert!((FRESH.sensor_depth_m(p) - 1.0).abs() < 1e-12);
        assert!((FRESH.microphone_z_m(p) - (2.7 - 1.0 - 0.05)).abs() < 1e-12);
        for z in [0.0, 0.4, 1.9, 2.6] {
            assert!((FRESH.microphone_z_m(FRESH.pressure_pa_at(z)) - z).abs() < 1e-12, "{z}");
        }
        let fix = FRESH.fix(p, 20.0, 1);
        assert_eq!(fix.microphone_z_m, FRESH.microphone_z_m(p));
        // 1 m of water (0.098 bar) adds 0.016 m/s: small but counted.
        let at_surface = sound_speed_m_s(20.0, 0.0, 0.0);
        let c = fix.sound_speed_m_s.unwrap();
        assert!(c > at_surface && c < at_surface + 0.05);
    }

    #[test]
    fn a_temperature_outside_the_equation_gives_no_speed() {
        let p = FRESH.surface_pressure_pa + 5000.0;
        for bad in [f64::NAN, -0.5, 40.5, f64::INFINITY] {
            let fix = FRESH.fix(p, bad, 1);
            assert_eq!(fix.sound_speed_m_s, None, "{bad}");
            assert!(fix.microphone_z_m.is_finite(), "the depth stands: {bad}");
        }
        assert!(FRESH.fix(p, 0.0, 1).sound_speed_m_s.is_some());
        assert!(FRESH.fix(p, 40.0, 1).sound_speed_m_s.is_some());
    }

    #[test]
    fn the_z_sigma_adds_the_noise_of_the_mean_the_surface_and_the_density() {
        let rho_g = 998.0 * STANDARD_GRAVITY_M_S2;
        let p = FRESH.surface_pressure_pa + 2.0 * rho_g;
        // One reading: 30 Pa of noise and 3 Pa of surface, and 0.25 % of 2 m.
        let one = FRESH.fix(p, 20.0, 1).microphone_z_sigma_m;
        let expected = ((30.0f64.powi(2) + 9.0).sqrt() / rho_g).hypot(0.005);
        assert!((one - expected).abs() < 1e-12, "{one} vs {expected}");
        // The mean of 25 readings: the noise over 5; at the surface the density adds nothing.
        let mean = FRESH.fix(p, 20.0, 25).microphone_z_sigma_m;
        assert!(
            (mean - ((36.0f64 + 9.0).sqrt() / rho_g).hypot(0.005)).abs() < 1e-12,
            "{mean}"
        );
        let at_surface = FRESH.fix(FRESH.surface_pressure_pa, 20.0, 1).microphone_z_sigma_m;
        assert!((at_surface - (909.0f64).sqrt() / rho_g).abs() < 1e-12, "{at_surface}");
    }

    #[test]
    fn the_surface_is_the_mean_of_the_first_readings_with_their_spread() {
        assert_eq!(surface_estimate(&[]), None);
        let one = surface_estimate(&[101_000.0]).unwrap();
        assert_eq!((one.pressure_pa, one.reading_sigma_pa), (101_000.0, None));
        let s = surface_estimate(&[101_000.0, 101_010.0, 101_020.0, 101_030.0]).unwrap();
        assert_eq!(s.pressure_pa, 101_015.0);
        let sigma = (500.0f64 / 3.0).sqrt();
        assert!((s.reading_sigma_pa.unwrap() - sigma).abs() < 1e-9, "{s:?}");
        assert!((s.mean_sigma_pa.unwrap() - sigma / 2.0).abs() < 1e-9, "{s:?}");
    }
}
