//! [`Ms5837`]: the MS5837's command sequence over any [`Ms5837Bus`], so that it is tested on a
//! simulated chip here and runs on the Pi's I2C through rppal (`i2c`, cargo feature `depth`).
//! Commands (datasheets, "I2C interface"): reset 0x1E; PROM read 0xA0 + 2k for word k, two
//! bytes, MSB first; convert D1 0x40 + 2·OSR index, D2 0x50 + 2·OSR index; ADC read 0x00,
//! three bytes, after the conversion time (read early, the ADC gives 0). Each command is its
//! own write then read, with a stop between, as the datasheets draw them.

use std::time::Duration;

use super::ms5837::{adc_value, Calibration, Oversampling, Variant};
use super::{DepthError, DepthReading, DepthSensor};

const RESET: u8 = 0x1E;
const PROM_READ: u8 = 0xA0;
const ADC_READ: u8 = 0x00;
/// The datasheets' reset time is 2.8 ms; Blue Robotics waits 10 ms.
const RESET_WAIT: Duration = Duration::from_millis(10);

/// One I2C device's transfers; the error is what went wrong, in words.
pub trait Ms5837Bus: Send {
    /// Writes one command byte.
    fn send(&mut self, command: u8) -> Result<(), String>;
    /// Reads exactly `buffer.len()` bytes.
    fn receive(&mut self, buffer: &mut [u8]) -> Result<(), String>;
    /// Waits (the chip converts meanwhile).
    fn wait(&mut self, duration: Duration);
}

/// An MS5837 (Bar30 or Bar02) on a bus.
pub struct Ms5837<B> {
    bus: B,
    /// Named in errors: the Linux bus number and the 7-bit address.
    bus_number: u8,
    address: u8,
    variant: Variant,
    oversampling: Oversampling,
    calibration: Calibration,
}

impl<B: Ms5837Bus> Ms5837<B> {
    /// Resets the sensor and reads its calibration (CRC checked). A PROM whose version field
    /// is not `variant`'s is taken with a warning: the field is the factory's, and the
    /// configuration says which sensor is fitted.
    pub fn start(
        mut bus: B,
        (bus_number, address): (u8, u8),
        variant: Variant,
        oversampling: Oversampling,
    ) -> Result<Ms5837<B>, DepthError> {
        let error = |what: &str, reason: String| DepthError::Bus {
            bus: bus_number,
            address,
            reason: format!("{what}: {reason}"),
        };
        bus.send(RESET).map_err(|e| error("reset", e))?;
        bus.wait(RESET_WAIT);
        let mut words = [0u16; 7];
        for (k, word) in (0u8..).zip(words.iter_mut()) {
            let mut bytes = [0u8; 2];
            bus.send(PROM_READ + 2 * k).map_err(|e| error("PROM read", e))?;
            bus.receive(&mut bytes).map_err(|e| error("PROM read", e))?;
            *word = u16::from_be_bytes(bytes);
        }
        let calibration = Calibration::from_prom(&words)?;
        if !variant.version_ids().contains(&calibration.version) {
            log::warn!(
                "depth sensor at {address:#04x}: its PROM's version field {:#04x} is not a {variant:?}'s \
                 ({:#04x?}); reading it as configured",
                calibration.version,
                variant.version_ids()
            );
        }
        Ok(Ms5837 {
            bus,
            bus_number,
            address,
            variant,
            oversampling,
            calibration,
        })
    }

    fn error(&self, what: &str, reason: String) -> DepthError {
        DepthError::Bus {
            bus: self.bus_number,
            address: self.address,
            reason: format!("{what}: {reason}"),
        }
    }

    /// Starts a conversion, waits for it and reads the ADC.
    fn convert(&mut self, command: u8, what: &str) -> Result<u32, DepthError> {
        self.bus.send(command).map_err(|e| self.error(what, e))?;
        let wait = Duration::from_micros(u64::from(self.oversampling.conversion_time_us()));
        self.bus.wait(wait);
        self.bus.send(ADC_READ).map_err(|e| self.error(what, e))?;
        let mut bytes = [0u8; 3];
        self.bus.receive(&mut bytes).map_err(|e| self.error(what, e))?;
        Ok(adc_value(bytes))
    }
}

impl<B: Ms5837Bus> DepthSensor for Ms5837<B> {
    fn read(&mut self) -> Result<DepthReading, DepthError> {
        let d1 = self.convert(self.oversampling.convert_d1_command(), "pressure conversion")?;
        let d2 = self.convert(self.oversampling.convert_d2_command(), "temperature conversion")?;
        Ok(self.calibration.reading(self.variant, d1, d2)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::depth::ms5837::{CalibrationError, ConversionError};

    /// The 30BA datasheet's conversion times (max, ms) by OSR index: the chip answers an ADC
    /// read sooner than these with 0.
    const MAX_CONVERSION_MS: [f64; 6] = [0.60, 1.17, 2.28, 4.54, 9.04, 18.08];

    /// An MS5837 as its datasheet describes it, holding the worked example's PROM and D1 / D2.
    struct Chip {
        prom: [u16; 7],
        adc: [u32; 2],
        /// The conversion under way: which ADC value and how long it needs.
        converting: Option<(u32, Duration)>,
        waited: Duration,
        /// What the next read returns.
        answer: Vec<u8>,
        commands: Vec<u8>,
        fail_on: Option<u8>,
        /// How much slower than the datasheet's maxima it converts.
        slowdown: f64,
    }

    impl Chip {
        fn new(prom: [u16; 7]) -> Chip {
            Chip {
                prom,
                adc: [4958179, 6815414],
                converting: None,
                waited: Duration::ZERO,
                answer: Vec::new(),
                commands: Vec::new(),
                fail_on: None,
                slowdown: 1.0,
            }
        }
    }

    impl Ms5837Bus for &mut Chip {
        fn send(&mut self, command: u8) -> Result<(), String> {
            self.commands.push(command);
            if self.fail_on == Some(command) {
                return Err("Remote I/O error (os error 121)".into());
            }
            match command {
                RESET => self.answer.clear(),
                0xA0..=0xAE if command % 2 == 0 => {
                    let word = self.prom.get(usize::from(command - 0xA0) / 2).copied().unwrap_or(0);
                    self.answer = word.to_be_bytes().to_vec();
                }
                0x40..=0x4A | 0x50..=0x5A if command % 2 == 0 => {
                    let osr = usize::from(command & 0x0F) / 2;
                    let value = self.adc[usize::from(command >= 0x50)];
                    let needs = Duration::from_secs_f64(MAX_CONVERSION_MS[osr] * self.slowdown / 1e3);
                    self.converting = Some((value, needs));
                    self.waited = Duration::ZERO;
                }
                ADC_READ => {
                    let value = match self.converting.take() {
                        Some((value, needs)) if self.waited >= needs => value,
                        _ => 0,
                    };
                    self.answer = value.to_be_bytes()[1..].to_vec();
                }
                _ => return Err(format!("no such command {command:#04x}")),
            }
            Ok(())
        }

        fn receive(&mut self, buffer: &mut [u8]) -> Result<(), String> {
            if self.answer.len() != buffer.len() {
                return Err(format!("{} bytes asked, {} ready", buffer.len(), self.answer.len()));
            }
            buffer.copy_from_slice(&self.answer);
            Ok(())
        }

        fn wait(&mut self, duration: Duration) {
            self.waited += duration;
        }
    }

    const PROM_30BA: [u16; 7] = [0x9340, 34982, 36352, 20328, 22354, 26646, 26146];

    #[test]
    fn the_command_sequence_reads_the_datasheets_example_at_every_ratio() {
        for oversampling in Oversampling::ALL {
            let mut chip = Chip::new(PROM_30BA);
            let mut sensor = Ms5837::start(&mut chip, (1, 0x76), Variant::Bar30, oversampling).unwrap();
            let reading = sensor.read().unwrap();
            assert_eq!((reading.pressure_pa, reading.temperature_c), (399_980.0, 19.81));
            let (d1, d2) = (oversampling.convert_d1_command(), oversampling.convert_d2_command());
            let expected = [
                &[RESET][..],
                &[0xA0, 0xA2, 0xA4, 0xA6, 0xA8, 0xAA, 0xAC],
                &[d1, 0x00, d2, 0x00],
            ]
            .concat();
            assert_eq!(chip.commands, expected, "{oversampling:?}");
        }
    }

    #[test]
    fn a_bad_prom_or_a_failing_bus_is_an_error_naming_it() {
        let mut corrupt = PROM_30BA;
        corrupt[3] ^= 0x0100;
        let e = Ms5837::start(
            &mut Chip::new(corrupt),
            (1, 0x76),
            Variant::Bar30,
            Oversampling::Osr4096,
        )
        .err()
        .unwrap();
        assert!(
            matches!(e, DepthError::Calibration(CalibrationError::Crc { .. })),
            "{e}"
        );

        let e = Ms5837::start(
            &mut Chip::new([0xFFFF; 7]),
            (1, 0x76),
            Variant::Bar30,
            Oversampling::Osr4096,
        )
        .err()
        .unwrap();
        assert!(
            matches!(e, DepthError::Calibration(CalibrationError::NoDevice { word: 0xFFFF })),
            "{e}"
        );

        let mut chip = Chip::new(PROM_30BA);
        chip.fail_on = Some(0x48);
        let mut sensor = Ms5837::start(&mut chip, (1, 0x76), Variant::Bar30, Oversampling::Osr4096).unwrap();
        let e = sensor.read().unwrap_err().to_string();
        assert_eq!(
            e,
            "I2C bus 1, address 0x76: pressure conversion: Remote I/O error (os error 121)"
        );
    }

    /// A chip slower than its datasheet: the ADC answers 0 to a read that comes too early, and
    /// that is refused by name rather than taken for a pressure.
    #[test]
    fn an_adc_read_before_the_conversion_ends_is_refused() {
        let mut chip = Chip::new(PROM_30BA);
        chip.slowdown = 3.0;
        let mut sensor = Ms5837::start(&mut chip, (1, 0x76), Variant::Bar30, Oversampling::Osr4096).unwrap();
        let e = sensor.read().unwrap_err();
        assert!(
            matches!(
                e,
                DepthError::Conversion(ConversionError::NotReady { which: "D1 (pressure)" })
            ),
            "{e}"
        );
    }
}
