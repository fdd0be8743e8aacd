//! The robot's fins on the Raspberry Pi's GPIO through rppal (cargo feature `gpio`).
//!
//! Input: `[fins]`'s BCM pin numbers and polarity, and fin levels to write.
//! Output: the MOSFET gate pins driven on or off; [`fins_off`] drives them all off for
//! `fishloc fins-off`. Errors name the fix (the `gpio` group, a missing pin).

use crate::config::FinsConfig;
use crate::core::protocol::Fin;

use super::{FinError, FinOutput};

/// The robot's fins on Raspberry Pi GPIO through rppal.
pub struct GpioFins {
    tail: rppal::gpio::OutputPin,
    left: rppal::gpio::OutputPin,
    right: rppal::gpio::OutputPin,
    active_high: bool,
}

impl GpioFins {
    /// Opens the GPIO and claims the three BCM pins as outputs, driven off from the start. The
    /// pins stay outputs, off, when this is dropped (a released pin would leave the MOSFET gate
    /// floating).
    pub fn open(config: &FinsConfig) -> Result<GpioFins, FinError> {
        let gpio = rppal::gpio::Gpio::new().map_err(gpio_error)?;
        let claim = |fin: Fin, pin: u8| -> Result<rppal::gpio::OutputPin, FinError> {
            let raw = gpio.get(pin).map_err(|e| match gpio_error(e) {
                FinError::Gpio { reason } => FinError::Pin { fin, pin, reason },
                other => other,
            })?;
            let mut output = if config.active_high {
                raw.into_output_low()
            } else {
                raw.into_output_high()
            };
            output.set_reset_on_drop(false);
            Ok(output)
        };
        Ok(GpioFins {
            tail: claim(Fin::Tail, config.tail_pin)?,
            left: claim(Fin::Left, config.left_pin)?,
            right: claim(Fin::Right, config.right_pin)?,
            active_high: config.active_high,
        })
    }
}

fn gpio_error(e: rppal::gpio::Error) -> FinError {
    match e {
        rppal::gpio::Error::PermissionDenied(path) => FinError::GpioPermission { path },
        other => FinError::Gpio {
            reason: other.to_string(),
        },
    }
}

impl FinOutput for GpioFins {
    fn set(&mut self, fin: Fin, on: bool) -> Result<(), FinError> {
        let pin = match fin {
            Fin::Tail => &mut self.tail,
            Fin::Left => &mut self.left,
            Fin::Right => &mut self.right,
        };
        if on == self.active_high {
            pin.set_high();
        } else {
            pin.set_low();
        }
        Ok(())
    }

    fn all_off(&mut self) -> Result<(), FinError> {
        Fin::ALL.into_iter().try_for_each(|fin| self.set(fin, false))
    }
}

/// Drives every fin pin off on the GPIO: `fishloc fins-off`, run by systemd's `ExecStopPost`
/// because no destructor runs when the daemon is killed.
pub fn fins_off(config: &FinsConfig) -> Result<(), FinError> {
    let mut fins = GpioFins::open(config)?;
    fins.all_off()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gpio_permission_error_says_to_join_the_gpio_group() {
        let e = gpio_error(rppal::gpio::Error::PermissionDenied("/dev/gpiomem".into())).to_string();
        assert!(e.contains("/dev/gpiomem") && e.contains("`gpio` group"), "{e}");
        let e = gpio_error(rppal::gpio::Error::UnknownModel).to_string();
        assert!(e.starts_with("cannot open GPIO"), "{e}");
    }

    #[test]
    fn fins_off_without_gpio_hardware_is_an_error_not_a_panic() {
        if std::path::Path::new("/dev/gpiomem").exists() || std::path::Path::new("/dev/gpiochip0").exists() {
            eprintln!("skipping: this machine has GPIO; fins_off would drive real pins");
            return;
        }
        let e = fins_off(&crate::config::Config::default().fins)
            .unwrap_err()
            .to_string();
        assert!(e.contains("GPIO"), "{e}");
    }
}
