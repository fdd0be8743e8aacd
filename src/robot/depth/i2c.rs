//! [`Ms5837`]: the MS5837 on the Raspberry Pi's I2C through rppal (cargo feature `depth`).
//! Commands (datasheets, "I2C interface"): reset 0x1E; PROM read 0xA0 + 2k for word k, two
//! bytes, MSB first; convert D1 0x40 + 2·OSR index, D2 0x50 + 2·OSR index; ADC read 0x00,
//! three bytes, after the conversion time. Each command is its own write then read, with a
//! stop between, as the datasheets draw them.

use std::thread;
use std::time::Duration;

use rppal::i2c::I2c;

use super::ms5837::{adc_value, Calibration, Oversampling, Variant};
use super::{DepthError, DepthReading, DepthSensor};

const RESET: u8 = 0x1E;
const PROM_READ: u8 = 0xA0;
const ADC_READ: u8 = 0x00;
/// The datasheets' reset time is 2.8 ms; Blue Robotics waits 10 ms.
const RESET_WAIT: Duration = Duration::from_millis(10);

/// The bus to one device: commands and reads, with errors that name the bus and address.
struct Link {
    i2c: I2c,
    bus: u8,
    address: u8,
}

impl Link {
    fn error(&self, what: &str, reason: impl std::fmt::Display) -> DepthError {
        DepthError::Bus {
            bus: self.bus,
            address: self.address,
            reason: format!("{what}: {reason}"),
        }
    }

    fn command(&mut self, command: u8, what: &str) -> Result<(), DepthError> {
        match self.i2c.write(&[command]) {
            Ok(1) => Ok(()),
            Ok(n) => Err(self.error(what, format!("{n} of 1 byte written"))),
            Err(e) => Err(self.error(what, e)),
        }
    }

    fn receive(&mut self, buffer: &mut [u8], what: &str) -> Result<(), DepthError> {
        match self.i2c.read(buffer) {
            Ok(n) if n == buffer.len() => Ok(()),
            Ok(n) => Err(self.error(what, format!("{n} of {} bytes read", buffer.len()))),
            Err(e) => Err(self.error(what, e)),
        }
    }
}

/// An MS5837 (Bar30 or Bar02) on an I2C bus.
pub struct Ms5837 {
    link: Link,
    variant: Variant,
    oversampling: Oversampling,
    calibration: Calibration,
}

impl Ms5837 {
    /// Opens `/dev/i2c-<bus>`, resets the sensor at `address` and reads its calibration (CRC
    /// checked). A PROM whose version field is not `variant`'s is taken with a warning: the
    /// field is the factory's, and the configuration says which sensor is fitted.
    pub fn open(bus: u8, address: u8, variant: Variant, oversampling: Oversampling) -> Result<Ms5837, DepthError> {
        let bus_error = |what: &str, e: rppal::i2c::Error| DepthError::Bus {
            bus,
            address,
            reason: format!("{what}: {e}"),
        };
        let mut i2c = I2c::with_bus(bus).map_err(|e| bus_error("cannot open the bus", e))?;
        i2c.set_slave_address(u16::from(address))
            .map_err(|e| bus_error("cannot address the sensor", e))?;
        let mut link = Link { i2c, bus, address };
        link.command(RESET, "reset")?;
        thread::sleep(RESET_WAIT);
        let mut words = [0u16; 7];
        for (k, word) in (0u8..).zip(words.iter_mut()) {
            let mut bytes = [0u8; 2];
            link.command(PROM_READ + 2 * k, "PROM read")?;
            link.receive(&mut bytes, "PROM read")?;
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
            link,
            variant,
            oversampling,
            calibration,
        })
    }

    /// Starts a conversion, waits for it and reads the ADC.
    fn convert(&mut self, command: u8, what: &str) -> Result<u32, DepthError> {
        self.link.command(command, what)?;
        thread::sleep(Duration::from_micros(u64::from(self.oversampling.conversion_time_us())));
        self.link.command(ADC_READ, what)?;
        let mut bytes = [0u8; 3];
        self.link.receive(&mut bytes, what)?;
        Ok(adc_value(bytes))
    }
}

impl DepthSensor for Ms5837 {
    fn read(&mut self) -> Result<DepthReading, DepthError> {
        let d1 = self.convert(self.oversampling.convert_d1_command(), "pressure conversion")?;
        let d2 = self.convert(self.oversampling.convert_d2_command(), "temperature conversion")?;
        Ok(self.calibration.reading(self.variant, d1, d2)?)
    }
}
