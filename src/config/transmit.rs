//! The `[transmit]` section: the transmitter's output device. That the channel map has one
//! entry per speaker is a cross-section check in `super`, made before the entries are checked.

use serde::{Deserialize, Serialize};

use super::check::{cpal_device, Invalid};

/// The transmitter's output device (`fishloc transmit --play` on the Pi 4).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransmitConfig {
    /// cpal output device name: "default" or the card's name as `aplay -l` shows it in brackets
    /// (not an ALSA PCM string such as `plughw:CARD=Device,DEV=0`, which cpal 0.16 cannot open).
    pub device: String,
    /// Channels the device is opened with (at least the highest mapped channel + 1).
    pub channels: u16,
    /// Device channel (0-based) of each speaker, in play order.
    pub channel_map: Vec<u16>,
}

pub(super) fn validate(transmit: &TransmitConfig) -> Result<(), Invalid> {
    cpal_device("transmit.device", &transmit.device)?;
    if !(1..=32).contains(&transmit.channels) {
        return Err(Invalid::new(
            "transmit.channels",
            format!("{} must be between 1 and 32", transmit.channels),
        ));
    }
    for (i, &c) in transmit.channel_map.iter().enumerate() {
        if c >= transmit.channels {
            return Err(Invalid::new(
                format!("transmit.channel_map[{i}]"),
                format!(
                    "channel {c} does not exist with transmit.channels = {}",
                    transmit.channels
                ),
            ));
        }
        if transmit.channel_map[..i].contains(&c) {
            return Err(Invalid::new(
                format!("transmit.channel_map[{i}]"),
                format!("channel {c} is already used by another speaker"),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use super::super::Config;

    #[test]
    fn channel_map_entries_are_validated() {
        assert_eq!(Config::default().transmit.channel_map, [0, 1, 2, 3]);
        let e = refused(edited(|t| {
            t.replace("channel_map = [0, 1, 2, 3]", "channel_map = [0, 1, 2, 4]")
        }));
        assert!(e.contains("transmit.channel_map[3]"), "{e}");
        let e = refused(edited(|t| {
            t.replace("channel_map = [0, 1, 2, 3]", "channel_map = [0, 1, 1, 3]")
        }));
        assert!(e.contains("transmit.channel_map[2]") && e.contains("already"), "{e}");
    }
}
