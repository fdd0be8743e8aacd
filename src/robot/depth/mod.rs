//! The depth sensor edge: a pressure / temperature sensor in the water beside the microphone.
//!
//! What the room is for: the pressure gives the microphone's z independently of the speakers
//! (with it, three heard speakers fix x and y), and the water temperature the speed of sound
//! each cycle (1 °C is ~3 m/s, 0.2 % of every range). One trait, [`DepthSensor`] (one
//! [`DepthReading`]: absolute pressure in Pa and water temperature in °C, or a [`DepthError`]),
//! with its backends: `Ms5837` (Blue Robotics Bar30 / Bar02 on the Pi's I2C through rppal;
//! cargo feature `depth`) and the simulator's sensor ([`crate::sim::depth`], which implements
//! this trait; the robot does not import it). [`DepthGauge`] is what the daemon holds (from the
//! configuration: [`DepthGauge::open`]): a sensor and its [`WaterColumn`], with the surface
//! pressure taken at start, giving the microphone's z and the sound speed per reading.
//!
//! - `ms5837`: the MS5837's arithmetic (PROM CRC, compensation), pure, always built (fuzzed);
//! - `driver`: [`Ms5837`], its command sequence over any [`Ms5837Bus`] (tested on a simulated
//!   chip);
//! - `i2c`: [`RppalBus`], the bus through rppal, and [`open_ms5837_i2c`] (only with the
//!   `depth` feature).
//!
//! A small driver rather than an embedded-hal one (such as the `ms5837` crate): rppal speaks
//! embedded-hal only behind its `embedded-hal` features, a second set of traits and
//! dependencies for a bus of five commands.

mod driver;
#[cfg(feature = "depth")]
mod i2c;
pub mod ms5837;

use std::time::Duration;

use crate::config::{Config, DepthConfig, Tank, CONFIGURED_SURFACE_SIGMA_PA, MAX_AIR_PRESSURE_PA};
use crate::core::depth::{self, DepthFix, WaterColumn};

pub use driver::{Ms5837, Ms5837Bus};
#[cfg(feature = "depth")]
pub use i2c::{open as open_ms5837_i2c, RppalBus};

/// One reading of the sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthReading {
    /// Absolute pressure (Pa): the air's above the water plus the water's.
    pub pressure_pa: f64,
    pub temperature_c: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum DepthError {
    #[error("I2C bus {bus}, address {address:#04x}: {reason}")]
    Bus { bus: u8, address: u8, reason: String },
    #[error("the depth sensor's calibration PROM: {0}")]
    Calibration(#[from] ms5837::CalibrationError),
    #[error("the depth sensor's conversion: {0}")]
    Conversion(#[from] ms5837::ConversionError),
    #[error("backend {backend} was not built into this binary (cargo feature `{feature}`)")]
    NotBuilt {
        backend: &'static str,
        feature: &'static str,
    },
    #[error(
        "the depth sensor reads {pressure_pa:.0} Pa at start, more than the air's anywhere \
         ({max_pa:.0} Pa): the robot is under water, so the surface pressure cannot be taken now \
         (set depth.surface_pressure_pa, or start at the surface)"
    )]
    NotAtSurface { pressure_pa: f64, max_pa: f64 },
    #[error("backend \"sim\" is the simulator's sensor (crate::sim::depth), not the robot's")]
    Simulated,
    #[error("oversampling {ratio} is not one of the MS5837's ratios")]
    Oversampling { ratio: u16 },
}

/// Where depth readings come from.
pub trait DepthSensor: Send {
    /// One reading; blocks for the conversion (tens of ms at the highest oversampling).
    fn read(&mut self) -> Result<DepthReading, DepthError>;
}

/// A sensor and the water it is in: each reading → the microphone's z and the sound speed.
pub struct DepthGauge {
    sensor: Box<dyn DepthSensor>,
    water: WaterColumn,
    sample_period: Duration,
}

impl DepthGauge {
    /// Starts on `sensor` as `[depth]` says: the surface pressure is the configured one (known
    /// to [`CONFIGURED_SURFACE_SIGMA_PA`]), or the mean of the first `surface_readings`
    /// readings (the robot at the surface), whose spread, when larger than
    /// `depth.pressure_sigma_pa`, is then one reading's noise. Readings above any air pressure
    /// are refused ([`DepthError::NotAtSurface`]); a start less than ~1 m down is not caught
    /// here: its depth would be taken for the surface, so whoever restarts the gauge mid-dive
    /// must configure the surface pressure or check z against an acoustic fix.
    pub fn start(
        mut sensor: Box<dyn DepthSensor>,
        config: &DepthConfig,
        tank: &Tank,
    ) -> Result<DepthGauge, DepthError> {
        let floor_pa = config.pressure_sigma_pa;
        let (surface_pa, surface_sigma_pa, reading_sigma_pa) = match config.surface_pressure_pa {
            Some(p) => (p, CONFIGURED_SURFACE_SIGMA_PA, floor_pa),
            None => {
                let readings = (0..config.surface_readings.max(1))
                    .map(|_| sensor.read().map(|r| r.pressure_pa))
                    .collect::<Result<Vec<f64>, DepthError>>()?;
                let surface = depth::surface_estimate(&readings).expect("at least one reading was taken");
                if surface.pressure_pa > MAX_AIR_PRESSURE_PA {
                    return Err(DepthError::NotAtSurface {
                        pressure_pa: surface.pressure_pa,
                        max_pa: MAX_AIR_PRESSURE_PA,
                    });
                }
                let reading_sigma_pa = surface.reading_sigma_pa.unwrap_or(0.0).max(floor_pa);
                let mean_sigma_pa = reading_sigma_pa / (readings.len() as f64).sqrt();
                (surface.pressure_pa, mean_sigma_pa, reading_sigma_pa)
            }
        };
        Ok(DepthGauge {
            sensor,
            water: config.water_column(tank, surface_pa, surface_sigma_pa, reading_sigma_pa),
            sample_period: Duration::from_secs_f64(1.0 / config.sample_rate_hz),
        })
    }

    /// The daemon's gauge: the hardware sensor `config.depth` names, started; `Ok(None)` when
    /// there is no `[depth]` section or its backend is `"none"`. The simulated backend is the
    /// binary's to build ([`crate::sim::depth`], then [`DepthGauge::start`]).
    pub fn open(config: &Config) -> Result<Option<DepthGauge>, DepthError> {
        let Some(depth) = &config.depth else {
            return Ok(None);
        };
        open_hardware(depth)?
            .map(|sensor| DepthGauge::start(sensor, depth, &config.tank))
            .transpose()
    }

    /// One reading as the microphone's z (with its 1-sigma) and the sound speed there (none at
    /// a temperature outside the equation's range: the depth stands without it).
    pub fn read(&mut self) -> Result<DepthFix, DepthError> {
        self.read_mean(1)
    }

    /// The mean of `count` readings taken back to back (at least one) as one fix: the noise of
    /// the mean is one reading's over √count (the daemon spreads them over a capture window).
    pub fn read_mean(&mut self, count: usize) -> Result<DepthFix, DepthError> {
        let count = count.max(1);
        let (mut pressure_pa, mut temperature_c) = (0.0, 0.0);
        for _ in 0..count {
            let reading = self.sensor.read()?;
            pressure_pa += reading.pressure_pa / count as f64;
            temperature_c += reading.temperature_c / count as f64;
        }
        Ok(self.water.fix(pressure_pa, temperature_c, count))
    }

    /// The water column, with the surface pressure in use.
    pub fn water(&self) -> &WaterColumn {
        &self.water
    }

    /// How often to read (`depth.sample_rate_hz`).
    pub fn sample_period(&self) -> Duration {
        self.sample_period
    }
}

/// The MS5837 backends' sensor, opened as `[depth]` says (`Ok(None)` for `backend = "none"`).
/// The simulated sensor is the simulator's (`crate::sim::depth`): asked for here, it is an error.
pub fn open_hardware(config: &DepthConfig) -> Result<Option<Box<dyn DepthSensor>>, DepthError> {
    use crate::config::DepthBackend;
    let variant = match config.backend {
        DepthBackend::None => return Ok(None),
        DepthBackend::Sim => return Err(DepthError::Simulated),
        DepthBackend::Ms5837Bar30 => ms5837::Variant::Bar30,
        DepthBackend::Ms5837Bar02 => ms5837::Variant::Bar02,
    };
    open_ms5837(config, variant)
}

#[cfg(feature = "depth")]
fn open_ms5837(config: &DepthConfig, variant: ms5837::Variant) -> Result<Option<Box<dyn DepthSensor>>, DepthError> {
    let oversampling = ms5837::Oversampling::from_ratio(config.oversampling).ok_or(DepthError::Oversampling {
        ratio: config.oversampling,
    })?;
    let sensor = open_ms5837_i2c(config.i2c_bus, config.i2c_address, variant, oversampling)?;
    Ok(Some(Box::new(sensor)))
}

#[cfg(not(feature = "depth"))]
fn open_ms5837(_config: &DepthConfig, variant: ms5837::Variant) -> Result<Option<Box<dyn DepthSensor>>, DepthError> {
    Err(DepthError::NotBuilt {
        backend: match variant {
            ms5837::Variant::Bar30 => "ms5837_30ba",
            ms5837::Variant::Bar02 => "ms5837_02ba",
        },
        feature: "depth",
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sensor that replays readings.
    struct Replay(std::vec::IntoIter<DepthReading>);

    impl DepthSensor for Replay {
        fn read(&mut self) -> Result<DepthReading, DepthError> {
            self.0.next().ok_or(DepthError::Bus {
                bus: 1,
                address: 0x76,
                reason: "no more readings".into(),
            })
        }
    }

    fn replay(pressures_pa: &[f64], temperature_c: f64) -> Box<dyn DepthSensor> {
        let readings: Vec<DepthReading> = pressures_pa
            .iter()
            .map(|&pressure_pa| DepthReading {
                pressure_pa,
                temperature_c,
            })
            .collect();
        Box::new(Replay(readings.into_iter()))
    }

    #[test]
    fn the_surface_pressure_is_taken_at_start_unless_configured() {
        let config = Config::default();
        let mut depth = config.depth.clone().unwrap();
        depth.surface_readings = 2;
        // Two readings at the surface, then one 1 m of fresh water down.
        let one_metre = depth.water.density_kg_m3() * depth::STANDARD_GRAVITY_M_S2;
        let sensor = replay(&[100_990.0, 101_010.0, 101_000.0 + one_metre], 20.0);
        let mut gauge = DepthGauge::start(sensor, &depth, &config.tank).unwrap();
        let water = *gauge.water();
        assert_eq!(water.surface_pressure_pa, 101_000.0);
        // Their spread (14 Pa) is below the configured floor (30 Pa): the floor is one reading's noise.
        assert_eq!(water.reading_sigma_pa, 30.0);
        assert!(
            (water.surface_pressure_sigma_pa - 30.0 / 2f64.sqrt()).abs() < 1e-9,
            "{water:?}"
        );
        let fix = gauge.read().unwrap();
        assert!((fix.sensor_depth_m - 1.0).abs() < 1e-9, "{fix:?}");
        assert!((fix.microphone_z_m - 1.7).abs() < 1e-9, "{fix:?}");
        assert!((fix.sound_speed_m_s.unwrap() - 1482.4).abs() < 0.1, "{fix:?}");
        assert!((0.003..0.005).contains(&fix.microphone_z_sigma_m), "{fix:?}");
        assert_eq!(gauge.sample_period(), Duration::from_millis(100));

        // Two readings spread wider than the floor: their spread is the noise.
        let sensor = replay(&[100_900.0, 101_100.0], 20.0);
        let gauge = DepthGauge::start(sensor, &depth, &config.tank).unwrap();
        assert!((gauge.water().reading_sigma_pa - 100.0 * 2f64.sqrt()).abs() < 1e-9);

        depth.surface_pressure_pa = Some(100_000.0);
        let gauge = DepthGauge::start(replay(&[], 20.0), &depth, &config.tank).unwrap();
        assert_eq!(gauge.water().surface_pressure_pa, 100_000.0);
        assert_eq!(gauge.water().surface_pressure_sigma_pa, CONFIGURED_SURFACE_SIGMA_PA);
    }

    #[test]
    fn the_mean_of_readings_is_one_fix_with_the_noise_of_the_mean() {
        let config = Config::default();
        let mut depth = config.depth.clone().unwrap();
        depth.surface_pressure_pa = Some(101_000.0);
        let sensor = replay(&[110_000.0, 110_200.0, 110_400.0, 110_600.0], 20.0);
        let mut gauge = DepthGauge::start(sensor, &depth, &config.tank).unwrap();
        let mean = gauge.read_mean(4).unwrap();
        let water = *gauge.water();
        assert_eq!(mean, water.fix(110_300.0, 20.0, 4));
        assert!(mean.microphone_z_sigma_m < water.fix(110_300.0, 20.0, 1).microphone_z_sigma_m);
        assert!(gauge.read_mean(1).is_err(), "the replay is exhausted");
    }

    #[test]
    fn a_failing_sensor_is_an_error_a_temperature_beyond_the_formula_only_loses_the_speed() {
        let config = Config::default();
        let depth = config.depth.clone().unwrap();
        let e = DepthGauge::start(replay(&[101_000.0], 20.0), &depth, &config.tank)
            .err()
            .unwrap();
        assert!(e.to_string().contains("no more readings"), "{e}");
        let mut fixed = depth.clone();
        fixed.surface_pressure_pa = Some(101_000.0);
        let mut gauge = DepthGauge::start(replay(&[105_000.0], 45.0), &fixed, &config.tank).unwrap();
        let fix = gauge.read().unwrap();
        assert_eq!((fix.temperature_c, fix.sound_speed_m_s), (45.0, None));
        assert!((fix.sensor_depth_m - 4000.0 / (998.0 * depth::STANDARD_GRAVITY_M_S2)).abs() < 1e-9);
    }

    #[test]
    fn no_backend_opens_nothing_and_the_simulator_is_not_the_robots() {
        let mut config = Config::default();
        assert!(DepthGauge::open(&config).unwrap().is_none());
        let mut depth = config.depth.take().unwrap();
        assert!(DepthGauge::open(&config).unwrap().is_none());
        assert!(open_hardware(&depth).unwrap().is_none());
        depth.backend = crate::config::DepthBackend::Sim;
        assert!(matches!(open_hardware(&depth), Err(DepthError::Simulated)));
    }
}
