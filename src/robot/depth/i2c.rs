//! The MS5837 on the Raspberry Pi's I2C through rppal (cargo feature `depth`): [`RppalBus`] is
//! the [`Ms5837Bus`] of `/dev/i2c-<n>`, [`open`] starts an [`Ms5837`] on it.

use std::io::ErrorKind;
use std::thread;
use std::time::Duration;

use rppal::i2c::I2c;

use super::driver::{Ms5837, Ms5837Bus};
use super::ms5837::{Oversampling, Variant};
use super::DepthError;

/// One device on a Linux I2C bus.
pub struct RppalBus(I2c);

impl Ms5837Bus for RppalBus {
    fn send(&mut self, command: u8) -> Result<(), String> {
        match self.0.write(&[command]) {
            Ok(1) => Ok(()),
            Ok(n) => Err(format!("{n} of 1 byte written")),
            Err(e) => Err(e.to_string()),
        }
    }

    fn receive(&mut self, buffer: &mut [u8]) -> Result<(), String> {
        match self.0.read(buffer) {
            Ok(n) if n == buffer.len() => Ok(()),
            Ok(n) => Err(format!("{n} of {} bytes read", buffer.len())),
            Err(e) => Err(e.to_string()),
        }
    }

    fn wait(&mut self, duration: Duration) {
        thread::sleep(duration);
    }
}

/// What to do about an error opening the bus, where the cause is a common one.
fn open_error(bus: u8, address: u8, e: &rppal::i2c::Error) -> DepthError {
    let hint = match e {
        rppal::i2c::Error::Io(io) if io.kind() == ErrorKind::PermissionDenied => {
            ": add the user running fishloc to the `i2c` group (`sudo usermod -aG i2c <user>`, then log in again)"
        }
        rppal::i2c::Error::Io(io) if io.kind() == ErrorKind::NotFound => {
            ": enable I2C (`sudo raspi-config nonint do_i2c 0`, or `dtparam=i2c_arm=on` in config.txt) and reboot"
        }
        _ => "",
    };
    DepthError::Bus {
        bus,
        address,
        reason: format!("cannot open /dev/i2c-{bus}: {e}{hint}"),
    }
}

/// Opens `/dev/i2c-<bus>`, addresses the sensor at `address` and starts it.
pub fn open(
    bus: u8,
    address: u8,
    variant: Variant,
    oversampling: Oversampling,
) -> Result<Ms5837<RppalBus>, DepthError> {
    let mut i2c = I2c::with_bus(bus).map_err(|e| open_error(bus, address, &e))?;
    i2c.set_slave_address(u16::from(address))
        .map_err(|e| open_error(bus, address, &e))?;
    Ms5837::start(RppalBus(i2c), (bus, address), variant, oversampling)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn common_open_errors_say_what_to_do() {
        let denied = rppal::i2c::Error::Io(std::io::Error::from(ErrorKind::PermissionDenied));
        let e = open_error(1, 0x76, &denied).to_string();
        assert!(e.starts_with("I2C bus 1, address 0x76: cannot open /dev/i2c-1"), "{e}");
        assert!(e.contains("`i2c` group"), "{e}");
        let missing = rppal::i2c::Error::Io(std::io::Error::from(ErrorKind::NotFound));
        assert!(open_error(1, 0x76, &missing).to_string().contains("enable I2C"));
        let other = open_error(1, 0x76, &rppal::i2c::Error::InvalidSlaveAddress(0x80)).to_string();
        assert!(!other.contains("group") && !other.contains("enable"), "{other}");
    }
}
