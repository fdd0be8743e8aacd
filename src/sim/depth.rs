//! The simulated depth sensor: the robot's [`DepthSensor`] in the simulated tank. Given the
//! microphone's true z over time (and the water's temperature, `[depth.sim]`), each reading is
//! the pressure the sensor's port feels there, plus a constant offset and Gaussian noise, and
//! the temperature plus noise. Readings are `1 / depth.sample_rate_hz` apart on the sensor's
//! own clock, which starts at 0: the n-th reading is taken at `n / sample_rate_hz` seconds.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::config::{Config, DepthBackend, DepthConfig, SimDepthConfig, Tank};
use crate::core::depth::{sound_speed_m_s, WaterColumn};
use crate::robot::depth::{DepthError, DepthReading, DepthSensor};

/// The speed of sound the simulated tank renders at: its water's, from `[depth.sim]`'s
/// temperature and `depth.salinity_ppt` (at the surface: the tank's 2.7 m of water add
/// 0.04 m/s), when the simulated sensor is configured, so that `run --sim` locates at the speed
/// it renders at (1482.3 m/s at 20 °C in fresh water); else the configured `sound_speed_m_s`.
pub fn water_sound_speed_m_s(config: &Config) -> f64 {
    match &config.depth {
        Some(
            depth @ DepthConfig {
                backend: DepthBackend::Sim,
                sim: Some(sim),
                ..
            },
        ) => sound_speed_m_s(sim.water_temperature_c, depth.salinity_ppt, 0.0),
        _ => config.sound_speed_m_s,
    }
}

/// The microphone's true z (m) at a time (s) since the sensor started.
pub type Trajectory = Box<dyn FnMut(f64) -> f64 + Send>;

pub struct SimDepthSensor {
    /// The true water column: the simulated air's pressure at the surface.
    water: WaterColumn,
    sim: SimDepthConfig,
    trajectory: Trajectory,
    period_s: f64,
    readings: u64,
    rng: ChaCha8Rng,
}

#[derive(Debug, thiserror::Error)]
#[error("depth.backend = \"sim\" needs a [depth.sim] table")]
pub struct NoSimTable;

impl SimDepthSensor {
    /// The sensor `[depth]` and `[depth.sim]` describe, following `trajectory`.
    pub fn new(config: &DepthConfig, tank: &Tank, trajectory: Trajectory) -> Result<SimDepthSensor, NoSimTable> {
        let sim = config.sim.ok_or(NoSimTable)?;
        Ok(SimDepthSensor {
            // The truth: its surface and noise figures are not used.
            water: config.water_column(tank, sim.air_pressure_pa, 0.0, 0.0),
            sim,
            trajectory,
            period_s: 1.0 / config.sample_rate_hz,
            readings: 0,
            rng: ChaCha8Rng::seed_from_u64(sim.seed),
        })
    }

    /// The sensor with the microphone held at `z_m`.
    pub fn at(config: &DepthConfig, tank: &Tank, z_m: f64) -> Result<SimDepthSensor, NoSimTable> {
        SimDepthSensor::new(config, tank, Box::new(move |_| z_m))
    }

    /// When the next reading is taken (s since the sensor started).
    pub fn next_reading_s(&self) -> f64 {
        self.readings as f64 * self.period_s
    }
}

impl DepthSensor for SimDepthSensor {
    fn read(&mut self) -> Result<DepthReading, DepthError> {
        let at_s = self.next_reading_s();
        let z = (self.trajectory)(at_s);
        self.readings += 1;
        let pressure_noise: f64 = self.rng.sample(StandardNormal);
        let temperature_noise: f64 = self.rng.sample(StandardNormal);
        Ok(DepthReading {
            pressure_pa: self.water.pressure_pa_at(z)
                + self.sim.pressure_offset_pa
                + self.sim.pressure_noise_pa * pressure_noise,
            temperature_c: self.sim.water_temperature_c + self.sim.temperature_noise_c * temperature_noise,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::depth::STANDARD_GRAVITY_M_S2;
    use crate::robot::depth::DepthGauge;

    fn config() -> (DepthConfig, Tank) {
        let c = Config::default();
        let mut depth = c.depth.unwrap();
        depth.sensor_above_microphone_m = 0.04;
        (depth, c.tank)
    }

    /// 1 sigma of z (m) for a pressure noise of `noise_pa`.
    fn z_sigma(depth: &DepthConfig, noise_pa: f64) -> f64 {
        noise_pa / (depth.water.density_kg_m3() * STANDARD_GRAVITY_M_S2)
    }

    #[test]
    fn readings_converted_back_give_the_true_z_within_their_noise() {
        let (mut depth, tank) = config();
        depth.surface_pressure_pa = Some(101_325.0);
        let sim = depth.sim.as_mut().unwrap();
        sim.pressure_noise_pa = 50.0;
        sim.temperature_noise_c = 0.05;
        let sigma = z_sigma(&depth, 50.0);
        for z in [0.3, 1.35, 2.5] {
            let sensor = SimDepthSensor::at(&depth, &tank, z).unwrap();
            let mut gauge = DepthGauge::start(Box::new(sensor), &depth, &tank).unwrap();
            let fixes: Vec<_> = (0..400).map(|_| gauge.read().unwrap()).collect();
            let errors: Vec<f64> = fixes.iter().map(|f| f.microphone_z_m - z).collect();
            let mean = errors.iter().sum::<f64>() / errors.len() as f64;
            let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
            // The mean of 400 readings within 4 sigma / 20; the spread as configured (±15 %).
            assert!(mean.abs() < 4.0 * sigma / 20.0, "z {z}: mean error {mean}");
            assert!((rms / sigma - 1.0).abs() < 0.15, "z {z}: rms {rms} vs sigma {sigma}");
            assert!(errors.iter().all(|e| e.abs() < 5.0 * sigma), "z {z}");
            let c = sound_speed_m_s(20.0, 0.0, 0.0);
            assert!(
                fixes.iter().all(|f| (f.sound_speed_m_s.unwrap() - c).abs() < 1.0),
                "z {z}"
            );
        }
    }

    #[test]
    fn an_offset_cancels_when_the_surface_is_taken_at_start_and_not_when_configured() {
        let (mut depth, tank) = config();
        let sim = depth.sim.as_mut().unwrap();
        sim.pressure_offset_pa = 2_000.0;
        sim.pressure_noise_pa = 5.0;
        let sigma = z_sigma(&depth, 5.0);
        // At the surface (the sensor's port at the water line) for the first 10 readings, then at 1.2 m.
        let surface = tank.depth_m() - depth.sensor_above_microphone_m;
        let trajectory = move |t: f64| if t < 1.0 { surface } else { 1.2 };
        let sensor = SimDepthSensor::new(&depth, &tank, Box::new(trajectory)).unwrap();
        let mut gauge = DepthGauge::start(Box::new(sensor), &depth, &tank).unwrap();
        let z = gauge.read().unwrap().microphone_z_m;
        assert!((z - 1.2).abs() < 5.0 * sigma, "{z}");

        depth.surface_pressure_pa = Some(101_325.0);
        let sensor = SimDepthSensor::at(&depth, &tank, 1.2).unwrap();
        let mut gauge = DepthGauge::start(Box::new(sensor), &depth, &tank).unwrap();
        let z = gauge.read().unwrap().microphone_z_m;
        let bias = -z_sigma(&depth, 2_000.0);
        assert!((z - 1.2 - bias).abs() < 5.0 * sigma, "{z}: expected a bias of {bias}");
    }

    /// The z's reported 1-sigma is honest: over 300 starts (surface taken from 10 readings, one
    /// reading 1.35 m down, 50 Pa of noise) the errors it normalises have an RMS of at most 1
    /// (below 1 by the density's share, which the simulated water does not have).
    #[test]
    fn the_reported_z_sigma_covers_the_error() {
        let (mut depth, tank) = config();
        let surface = tank.depth_m() - depth.sensor_above_microphone_m;
        let mut sum_squares = 0.0;
        let starts = 300;
        for seed in 0..starts {
            let sim = depth.sim.as_mut().unwrap();
            sim.pressure_noise_pa = 50.0;
            sim.seed = seed;
            let trajectory = move |t: f64| if t < 1.0 { surface } else { 1.35 };
            let sensor = SimDepthSensor::new(&depth, &tank, Box::new(trajectory)).unwrap();
            let fix = DepthGauge::start(Box::new(sensor), &depth, &tank)
                .unwrap()
                .read()
                .unwrap();
            sum_squares += ((fix.microphone_z_m - 1.35) / fix.microphone_z_sigma_m).powi(2);
        }
        let rms = (sum_squares / starts as f64).sqrt();
        println!("normalised RMS z error over {starts} starts: {rms:.3}");
        assert!((0.6..=1.05).contains(&rms), "normalised RMS error {rms}");
    }

    #[test]
    fn readings_follow_the_trajectory_at_the_sampling_rate() {
        let (mut depth, tank) = config();
        depth.sample_rate_hz = 5.0;
        depth.surface_pressure_pa = Some(101_325.0);
        depth.sim.as_mut().unwrap().pressure_noise_pa = 0.0;
        // Sinking at 0.1 m/s from 2 m.
        let mut sensor = SimDepthSensor::new(&depth, &tank, Box::new(|t| 2.0 - 0.1 * t)).unwrap();
        let water = depth.water_column(&tank, 101_325.0, 0.0, 0.0);
        for n in 0..20 {
            assert!((sensor.next_reading_s() - n as f64 * 0.2).abs() < 1e-12);
            let z = water.microphone_z_m(sensor.read().unwrap().pressure_pa);
            assert!((z - (2.0 - 0.02 * n as f64)).abs() < 1e-9, "reading {n}: {z}");
        }
    }

    #[test]
    fn the_sim_backend_without_its_table_is_refused() {
        let (mut depth, tank) = config();
        depth.sim = None;
        assert!(SimDepthSensor::at(&depth, &tank, 1.0).is_err());
    }
}
