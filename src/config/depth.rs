//! The `[depth]` section: the pressure / temperature sensor (an MS5837 on I2C, or the
//! simulator's), the water it sits in and where it is mounted. The whole section is optional:
//! without it the robot has no depth sensor, and configurations written before it load as
//! they did. [`DepthConfig::water_column`] turns it into the core's [`WaterColumn`].

use serde::de::{self, Unexpected, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::check::{non_negative, positive, Invalid};
use crate::core::depth::WaterColumn;
use crate::core::geometry::Tank;

/// Fresh water's density (kg/m³): 999.7 at 10 °C, 998.2 at 20 °C, 995.6 at 30 °C, so ±0.2 %
/// over a tank's range of temperatures (±0.5 cm of depth at 2.7 m).
pub const FRESH_WATER_KG_M3: f64 = 998.0;
/// Sea water's density at the surface (kg/m³; 35 ppt, 15 °C: 1025.9).
pub const SEA_WATER_KG_M3: f64 = 1025.0;
/// 1-sigma relative error of the densities above: fresh water over 10-30 °C, the sea's
/// salinity and temperature; an explicit density is taken as measured to 0.1 %.
const FRESH_DENSITY_RELATIVE_SIGMA: f64 = 0.0025;
const SEA_DENSITY_RELATIVE_SIGMA: f64 = 0.003;
const GIVEN_DENSITY_RELATIVE_SIGMA: f64 = 0.001;
/// 1-sigma error of a configured surface pressure (Pa): a barometer's reading carried to the
/// water, 1 hPa.
pub const CONFIGURED_SURFACE_SIGMA_PA: f64 = 100.0;
/// Largest per-reading noise a sensor may be given (Pa; 1 m of water is ~9800).
const MAX_PRESSURE_SIGMA_PA: f64 = 10_000.0;
/// Densities a water may be given explicitly (kg/m³): any lake to a saturated brine's start.
const DENSITY_RANGE_KG_M3: (f64, f64) = (950.0, 1100.0);
/// The sound speed formula's salinity range (ppt).
const MAX_SALINITY_PPT: f64 = 40.0;
/// The highest air pressure a surface may be at (Pa): above the highest on record (108.4 kPa).
pub const MAX_AIR_PRESSURE_PA: f64 = 110_000.0;
/// Air pressures a surface may be at (Pa): 5.5 km of altitude up to the highest on record.
const AIR_PRESSURE_RANGE_PA: (f64, f64) = (50_000.0, MAX_AIR_PRESSURE_PA);
/// Fastest reading rate (Hz): the daemon averages readings, it does not need more.
const MAX_SAMPLE_RATE_HZ: f64 = 50.0;
/// The farthest the sensor may sit from the microphone on a small robot fish (m).
const MAX_MOUNTING_OFFSET_M: f64 = 1.0;
/// Most readings averaged into the surface pressure at start.
const MAX_SURFACE_READINGS: u32 = 1000;
/// The largest constant error the simulated sensor may be given (Pa; 10 cm of water is ~980).
const MAX_SIM_OFFSET_PA: f64 = 10_000.0;

/// Which [`crate::robot::depth::DepthSensor`] gives the readings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DepthBackend {
    /// No sensor: the same as no `[depth]` section.
    #[serde(rename = "none")]
    None,
    /// Blue Robotics Bar30 (MS5837-30BA) on I2C (cargo feature `depth`).
    #[serde(rename = "ms5837_30ba")]
    Ms5837Bar30,
    /// Blue Robotics Bar02 (MS5837-02BA) on I2C (cargo feature `depth`).
    #[serde(rename = "ms5837_02ba")]
    Ms5837Bar02,
    /// The simulated sensor (`[depth.sim]`).
    #[serde(rename = "sim")]
    Sim,
}

/// The water's density: by kind, or given (kg/m³). In the file: `"fresh"`, `"sea"` or a number.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Water {
    Fresh,
    Sea,
    DensityKgM3(f64),
}

impl Water {
    pub fn density_kg_m3(self) -> f64 {
        match self {
            Water::Fresh => FRESH_WATER_KG_M3,
            Water::Sea => SEA_WATER_KG_M3,
            Water::DensityKgM3(density) => density,
        }
    }

    /// 1-sigma relative error of [`Water::density_kg_m3`].
    pub fn density_relative_sigma(self) -> f64 {
        match self {
            Water::Fresh => FRESH_DENSITY_RELATIVE_SIGMA,
            Water::Sea => SEA_DENSITY_RELATIVE_SIGMA,
            Water::DensityKgM3(_) => GIVEN_DENSITY_RELATIVE_SIGMA,
        }
    }
}

impl Serialize for Water {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            Water::Fresh => serializer.serialize_str("fresh"),
            Water::Sea => serializer.serialize_str("sea"),
            Water::DensityKgM3(density) => serializer.serialize_f64(*density),
        }
    }
}

struct WaterVisitor;

impl Visitor<'_> for WaterVisitor {
    type Value = Water;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("\"fresh\", \"sea\" or a density in kg/m³")
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<Water, E> {
        match v {
            "fresh" => Ok(Water::Fresh),
            "sea" => Ok(Water::Sea),
            _ => Err(E::invalid_value(Unexpected::Str(v), &self)),
        }
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<Water, E> {
        Ok(Water::DensityKgM3(v))
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<Water, E> {
        Ok(Water::DensityKgM3(v as f64))
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<Water, E> {
        Ok(Water::DensityKgM3(v as f64))
    }
}

impl<'de> Deserialize<'de> for Water {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Water, D::Error> {
        deserializer.deserialize_any(WaterVisitor)
    }
}

/// The depth sensor, the water and the mounting.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthConfig {
    pub backend: DepthBackend,
    /// The Linux I2C bus (`/dev/i2c-<n>`; 1 on the Pi's header).
    pub i2c_bus: u8,
    /// The sensor's 7-bit address (the MS5837's is 0x76).
    pub i2c_address: u8,
    /// The ADC's oversampling ratio: 256, 512, 1024, 2048, 4096 or 8192.
    pub oversampling: u16,
    /// Readings per second.
    pub sample_rate_hz: f64,
    /// 1-sigma noise of one reading's pressure (Pa), at least: the larger of it and the spread
    /// of the surface readings taken at start is the one the z's error is reckoned with.
    pub pressure_sigma_pa: f64,
    pub water: Water,
    pub salinity_ppt: f64,
    /// The air's pressure at the water surface (Pa); absent: the mean of the first
    /// `surface_readings` readings, taken at start with the robot at the surface.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surface_pressure_pa: Option<f64>,
    pub surface_readings: u32,
    /// z of the water surface (m); absent: the tank's depth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub water_surface_z_m: Option<f64>,
    /// How far the sensor's port sits above the microphone (m; negative below it).
    pub sensor_above_microphone_m: f64,
    /// The simulated sensor; required with `backend = "sim"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sim: Option<SimDepthConfig>,
}

/// The simulated sensor: the water it reads and its errors.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimDepthConfig {
    pub water_temperature_c: f64,
    /// The air's pressure at the simulated surface (Pa).
    pub air_pressure_pa: f64,
    /// Standard deviation of each reading's pressure (Pa; the Bar30's resolution is ~20 Pa at
    /// OSR 8192, its noise a few Pa more).
    pub pressure_noise_pa: f64,
    /// A constant error of every pressure (Pa).
    pub pressure_offset_pa: f64,
    /// Standard deviation of each reading's temperature (°C).
    pub temperature_noise_c: f64,
    pub seed: u64,
}

impl DepthConfig {
    /// The section as the core takes it, with a surface pressure and its 1-sigma (the
    /// configured one, or the one the robot took at start) and one reading's noise (Pa).
    pub fn water_column(
        &self,
        tank: &Tank,
        surface_pressure_pa: f64,
        surface_pressure_sigma_pa: f64,
        reading_sigma_pa: f64,
    ) -> WaterColumn {
        WaterColumn {
            density_kg_m3: self.water.density_kg_m3(),
            density_relative_sigma: self.water.density_relative_sigma(),
            salinity_ppt: self.salinity_ppt,
            surface_pressure_pa,
            surface_pressure_sigma_pa,
            reading_sigma_pa,
            surface_z_m: self.water_surface_z_m.unwrap_or_else(|| tank.depth_m()),
            sensor_above_microphone_m: self.sensor_above_microphone_m,
        }
    }
}

fn within(key: &str, v: f64, (lo, hi): (f64, f64), unit: &str) -> Result<(), Invalid> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("{v} {unit} must be within [{lo}, {hi}]")))
    }
}

pub(super) fn validate(depth: &DepthConfig) -> Result<(), Invalid> {
    if !(0x03..=0x77).contains(&depth.i2c_address) {
        return Err(Invalid::new(
            "depth.i2c_address",
            format!(
                "{:#04x} is not a 7-bit I2C device address (0x03..=0x77; the MS5837's is 0x76)",
                depth.i2c_address
            ),
        ));
    }
    if !matches!(depth.oversampling, 256 | 512 | 1024 | 2048 | 4096 | 8192) {
        return Err(Invalid::new(
            "depth.oversampling",
            format!(
                "{} is not one of the MS5837's ratios 256, 512, 1024, 2048, 4096, 8192",
                depth.oversampling
            ),
        ));
    }
    let rate = depth.sample_rate_hz;
    // One reading is two conversions of 2.5 µs per unit of ratio (the driver's wait).
    let reading_s = 2.0 * f64::from(depth.oversampling) * 2.5e-6;
    if !(rate.is_finite() && rate > 0.0 && rate <= MAX_SAMPLE_RATE_HZ) {
        return Err(Invalid::new(
            "depth.sample_rate_hz",
            format!("{rate} must be in (0, {MAX_SAMPLE_RATE_HZ}]"),
        ));
    }
    if rate * reading_s > 1.0 {
        return Err(Invalid::new(
            "depth.sample_rate_hz",
            format!(
                "{rate} Hz is faster than one reading at oversampling {} takes ({:.1} ms)",
                depth.oversampling,
                reading_s * 1e3
            ),
        ));
    }
    let sigma = depth.pressure_sigma_pa;
    if !(sigma.is_finite() && sigma > 0.0 && sigma <= MAX_PRESSURE_SIGMA_PA) {
        return Err(Invalid::new(
            "depth.pressure_sigma_pa",
            format!("{sigma} must be in (0, {MAX_PRESSURE_SIGMA_PA}]"),
        ));
    }
    if let Water::DensityKgM3(density) = depth.water {
        within("depth.water", density, DENSITY_RANGE_KG_M3, "kg/m³")?;
    }
    within("depth.salinity_ppt", depth.salinity_ppt, (0.0, MAX_SALINITY_PPT), "ppt")?;
    if let Some(p) = depth.surface_pressure_pa {
        within("depth.surface_pressure_pa", p, AIR_PRESSURE_RANGE_PA, "Pa")?;
    }
    if !(1..=MAX_SURFACE_READINGS).contains(&depth.surface_readings) {
        return Err(Invalid::new(
            "depth.surface_readings",
            format!(
                "{} must be between 1 and {MAX_SURFACE_READINGS}",
                depth.surface_readings
            ),
        ));
    }
    if let Some(z) = depth.water_surface_z_m {
        positive("depth.water_surface_z_m", z)?;
    }
    let offset = depth.sensor_above_microphone_m;
    within(
        "depth.sensor_above_microphone_m",
        offset,
        (-MAX_MOUNTING_OFFSET_M, MAX_MOUNTING_OFFSET_M),
        "m",
    )?;
    match (&depth.sim, depth.backend) {
        (None, DepthBackend::Sim) => Err(Invalid::new(
            "depth.sim",
            "is required with backend = \"sim\": the simulated sensor's water and errors",
        )),
        (Some(sim), _) => validate_sim(sim),
        (None, _) => Ok(()),
    }
}

fn validate_sim(sim: &SimDepthConfig) -> Result<(), Invalid> {
    // The sound speed formula's range of temperatures.
    within(
        "depth.sim.water_temperature_c",
        sim.water_temperature_c,
        (0.0, 40.0),
        "°C",
    )?;
    within(
        "depth.sim.air_pressure_pa",
        sim.air_pressure_pa,
        AIR_PRESSURE_RANGE_PA,
        "Pa",
    )?;
    non_negative("depth.sim.pressure_noise_pa", sim.pressure_noise_pa)?;
    within(
        "depth.sim.pressure_offset_pa",
        sim.pressure_offset_pa,
        (-MAX_SIM_OFFSET_PA, MAX_SIM_OFFSET_PA),
        "Pa",
    )?;
    non_negative("depth.sim.temperature_noise_c", sim.temperature_noise_c)
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use super::super::{Config, DEFAULT_TOML};
    use super::*;

    /// The default file with its `[depth]` key `key` set to `value`.
    fn with(key: &str, value: &str) -> Result<Config, super::super::ConfigError> {
        edited(|t| {
            let start = t.find("\n[depth]\n").expect("the template has a [depth] section");
            let (head, tail) = t.split_at(start);
            let line = tail
                .lines()
                .position(|l| l.starts_with(&format!("{key} =")) || l.starts_with(&format!("# {key} =")))
                .unwrap_or_else(|| panic!("no `{key}` in [depth]"));
            let mut lines: Vec<String> = tail.lines().map(str::to_string).collect();
            lines[line] = format!("{key} = {value}");
            format!("{head}{}\n", lines.join("\n"))
        })
    }

    #[test]
    fn the_template_documents_a_sensorless_depth_section() {
        let depth = Config::default().depth.expect("the template has a [depth] section");
        assert_eq!(depth.backend, DepthBackend::None);
        assert_eq!(depth.i2c_address, 0x76);
        assert_eq!(depth.water, Water::Fresh);
        assert_eq!(depth.surface_pressure_pa, None);
        assert!(depth.sim.is_some());
        let column = depth.water_column(&Config::default().tank, 101_325.0, 3.0, 30.0);
        assert_eq!((column.surface_z_m, column.density_kg_m3), (2.7, FRESH_WATER_KG_M3));
    }

    #[test]
    fn no_depth_section_means_no_sensor() {
        let start = DEFAULT_TOML.find("\n[depth]\n").unwrap();
        let end = DEFAULT_TOML[start + 1..].find("\n[output]").unwrap() + start + 1;
        let text = format!("{}{}", &DEFAULT_TOML[..start], &DEFAULT_TOML[end..]);
        assert!(!text.contains("\n[depth"));
        assert!(Config::from_toml_str(&text, "old.toml").unwrap().depth.is_none());
    }

    #[test]
    fn water_is_a_kind_or_a_density() {
        assert_eq!(
            with("water", "\"sea\"").unwrap().depth.unwrap().water.density_kg_m3(),
            1025.0
        );
        let w = with("water", "1003.5").unwrap().depth.unwrap().water;
        assert_eq!(w, Water::DensityKgM3(1003.5));
        assert_eq!(
            with("water", "1000").unwrap().depth.unwrap().water.density_kg_m3(),
            1000.0
        );
        let e = refused(with("water", "\"brackish\""));
        assert!(e.contains("\"fresh\", \"sea\" or a density"), "{e}");
        let e = refused(with("water", "10.0"));
        assert!(e.contains("depth.water") && e.contains("[950, 1100]"), "{e}");
    }

    #[test]
    fn depth_keys_are_validated_by_name() {
        for (key, value, says) in [
            ("i2c_address", "0x80", "not a 7-bit I2C device address"),
            ("oversampling", "4000", "not one of the MS5837's ratios"),
            ("sample_rate_hz", "0.0", "must be in (0, 50]"),
            ("sample_rate_hz", "50.0", "faster than one reading"),
            ("pressure_sigma_pa", "0.0", "must be in (0, 10000]"),
            ("salinity_ppt", "-1.0", "[0, 40]"),
            ("surface_pressure_pa", "1013.25", "[50000, 110000]"),
            ("surface_readings", "0", "between 1 and 1000"),
            ("water_surface_z_m", "nan", "positive finite"),
            ("sensor_above_microphone_m", "2.0", "[-1, 1]"),
            ("water_temperature_c", "50.0", "[0, 40]"),
            ("pressure_noise_pa", "-3.0", ">= 0"),
            ("pressure_offset_pa", "1e9", "[-10000, 10000]"),
        ] {
            let e = refused(with(key, value));
            assert!(
                e.contains(&format!("{key}`")) && e.contains(says),
                "{key} = {value}: {e}"
            );
        }
        let e = refused(edited(|t| t.replace("[depth.sim]", "[depth.simm]")));
        assert!(e.contains("simm"), "{e}");
        let e = refused(with("backend", "\"ms5837\""));
        assert!(e.contains("ms5837_30ba"), "{e}");
    }

    #[test]
    fn the_simulated_backend_needs_its_table() {
        let start = DEFAULT_TOML.find("\n[depth.sim]\n").unwrap();
        let end = DEFAULT_TOML[start + 1..].find("\n[output]").unwrap() + start + 1;
        let text = format!("{}{}", &DEFAULT_TOML[..start], &DEFAULT_TOML[end..])
            .replace("backend = \"none\"", "backend = \"sim\"");
        let e = Config::from_toml_str(&text, "sim.toml").unwrap_err().to_string();
        assert!(e.contains("key `depth.sim`: is required with backend = \"sim\""), "{e}");
    }
}
