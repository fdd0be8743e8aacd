//! The burst's frame: what a command burst says, as the 32-bit word its symbols carry.
//!
//! Input: a [`Frame`] (address, command, parameter, period index) to [`Frame::encode`], or a
//! received 32-bit word to [`Frame::decode`]. Output: the word (16 bits of fields, most
//! significant first, then their CRC-16/CCITT-FALSE), or the frame with its CRC checked.
//!
//! Layout (docs/COMMANDS.md): address 6 bits (0-62 a robot, 63 every robot), command 3,
//! parameter 4 (how long the command runs, s; 0 = the configured duration), period index modulo
//! 8 in 3, CRC 16.

use std::fmt;
use std::str::FromStr;

use serde::{Serialize, Serializer};

/// Bits in a burst's word.
pub const WORD_BITS: u32 = 32;
/// The address that names every robot.
pub const BROADCAST: u8 = 63;
/// The largest robot id (63 is the broadcast address).
pub const MAX_ROBOT_ID: u8 = 62;
/// The largest parameter (4 bits).
pub const MAX_PARAMETER: u8 = 15;
/// Periods the 3-bit period index tells apart.
pub const PERIOD_MODULUS: i64 = 8;

/// Whom a burst is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Address {
    Robot(u8),
    All,
}

impl Address {
    fn code(self) -> u8 {
        match self {
            Address::Robot(id) => id,
            Address::All => BROADCAST,
        }
    }

    fn from_code(code: u8) -> Address {
        if code == BROADCAST {
            Address::All
        } else {
            Address::Robot(code)
        }
    }

    /// Whether a robot with this id obeys a burst addressed so.
    pub fn includes(self, robot_id: u8) -> bool {
        self == Address::All || self == Address::Robot(robot_id)
    }
}

impl fmt::Display for Address {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Address::Robot(id) => write!(f, "{id}"),
            Address::All => f.write_str("all"),
        }
    }
}

impl FromStr for Address {
    type Err = String;
    fn from_str(s: &str) -> Result<Address, String> {
        if s.eq_ignore_ascii_case("all") {
            return Ok(Address::All);
        }
        match s.parse::<u8>() {
            Ok(id) if id <= MAX_ROBOT_ID => Ok(Address::Robot(id)),
            _ => Err(format!("`{s}` is not a robot id (0-{MAX_ROBOT_ID}) or `all`")),
        }
    }
}

impl Serialize for Address {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            Address::Robot(id) => serializer.serialize_u8(*id),
            Address::All => serializer.serialize_str("all"),
        }
    }
}

/// What a burst asks of the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BurstCommand {
    Forward,
    Left,
    Right,
    /// Ends any running command.
    Stop,
    Dive,
    Surface,
    Hold,
}

impl BurstCommand {
    pub const ALL: [BurstCommand; 7] = [
        BurstCommand::Forward,
        BurstCommand::Left,
        BurstCommand::Right,
        BurstCommand::Stop,
        BurstCommand::Dive,
        BurstCommand::Surface,
        BurstCommand::Hold,
    ];

    fn code(self) -> u8 {
        BurstCommand::ALL.iter().position(|&c| c == self).unwrap_or(0) as u8
    }

    pub fn name(self) -> &'static str {
        match self {
            BurstCommand::Forward => "forward",
            BurstCommand::Left => "left",
            BurstCommand::Right => "right",
            BurstCommand::Stop => "stop",
            BurstCommand::Dive => "dive",
            BurstCommand::Surface => "surface",
            BurstCommand::Hold => "hold",
        }
    }
}

impl fmt::Display for BurstCommand {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for BurstCommand {
    type Err = String;
    fn from_str(s: &str) -> Result<BurstCommand, String> {
        BurstCommand::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| format!("`{s}` is not a command (forward, left, right, stop, dive, surface, hold or none)"))
    }
}

/// One command burst's content.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    pub address: Address,
    pub command: BurstCommand,
    /// 0-15: how long the command runs (s), 0 for the configured duration.
    pub parameter: u8,
    /// The transmission's period index modulo [`PERIOD_MODULUS`].
    pub period: u8,
}

/// Why a received word is not a frame to act on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("CRC mismatch: the word carries {carried:#06x}, its fields give {computed:#06x}")]
    Crc { carried: u16, computed: u16 },
    #[error("command code 7 is reserved")]
    ReservedCommand,
}

impl Frame {
    /// The 32-bit word: fields (address, command, parameter, period) then their CRC. Fields out
    /// of range are masked to their widths.
    pub fn encode(&self) -> u32 {
        let fields = (u16::from(self.address.code() & 0x3f) << 10)
            | (u16::from(self.command.code()) << 7)
            | (u16::from(self.parameter & 0x0f) << 3)
            | u16::from(self.period & 0x07);
        (u32::from(fields) << 16) | u32::from(crc16(fields))
    }

    /// The frame a received word carries, when its CRC holds and its command is defined.
    pub fn decode(word: u32) -> Result<Frame, FrameError> {
        let fields = (word >> 16) as u16;
        let (carried, computed) = (word as u16, crc16(fields));
        if carried != computed {
            return Err(FrameError::Crc { carried, computed });
        }
        let command = *BurstCommand::ALL
            .get(usize::from((fields >> 7) & 0x07))
            .ok_or(FrameError::ReservedCommand)?;
        Ok(Frame {
            address: Address::from_code((fields >> 10) as u8),
            command,
            parameter: ((fields >> 3) & 0x0f) as u8,
            period: (fields & 0x07) as u8,
        })
    }

    /// The address a word names, whether or not its CRC holds (for the log).
    pub fn address_of(word: u32) -> Address {
        Address::from_code((word >> 26) as u8)
    }
}

/// The period index modulo [`PERIOD_MODULUS`], as a frame carries it.
pub fn period_code(period_index: i64) -> u8 {
    period_index.rem_euclid(PERIOD_MODULUS) as u8
}

/// CRC-16/CCITT-FALSE (polynomial 0x1021, initial 0xFFFF, no reflection, no final XOR) of the
/// two bytes of `fields`, most significant first.
pub fn crc16(fields: u16) -> u16 {
    let mut crc = 0xffffu16;
    for byte in fields.to_be_bytes() {
        crc ^= u16::from(byte) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_the_standard_check_value() {
        // The long-hand rule gives the standard check value of "123456789" (0x29B1); the
        // two-byte form agrees with it.
        let long_hand = |data: &[u8]| {
            let mut crc = 0xffffu32;
            for &b in data {
                for i in (0..8).rev() {
                    let bit = u32::from((b >> i) & 1) ^ (crc >> 15);
                    crc = ((crc << 1) & 0xffff) ^ if bit == 1 { 0x1021 } else { 0 };
                }
            }
            crc as u16
        };
        assert_eq!(long_hand(b"123456789"), 0x29b1);
        for fields in [0u16, 1, 0x1234, 0xfffe, 0xffff, 0x8000] {
            assert_eq!(crc16(fields), long_hand(&fields.to_be_bytes()), "{fields:#x}");
        }
    }

    #[test]
    fn every_frame_round_trips() {
        for code in 0..=BROADCAST {
            for command in BurstCommand::ALL {
                for (parameter, period) in [(0, 0), (15, 7), (5, 3)] {
                    let frame = Frame {
                        address: Address::from_code(code),
                        command,
                        parameter,
                        period,
                    };
                    assert_eq!(Frame::decode(frame.encode()), Ok(frame));
                    assert_eq!(Frame::address_of(frame.encode()), frame.address);
                }
            }
        }
    }

    #[test]
    fn codewords_differ_in_at_least_four_symbols() {
        // The demodulator's one-flip correction rests on this (2-bit symbols, CRC linear).
        let base = u32::from(crc16(0));
        let fewest = (1..=u16::MAX)
            .map(|fields| {
                let difference = ((u32::from(fields) << 16) | u32::from(crc16(fields))) ^ base;
                (0..16).filter(|n| (difference >> (2 * n)) & 0b11 != 0).count()
            })
            .min();
        assert_eq!(fewest, Some(4));
    }

    #[test]
    fn every_error_of_up_to_three_bits_is_caught() {
        let word = Frame {
            address: Address::Robot(5),
            command: BurstCommand::Left,
            parameter: 3,
            period: 6,
        }
        .encode();
        for a in 0..WORD_BITS {
            assert!(Frame::decode(word ^ (1 << a)).is_err());
            for b in a + 1..WORD_BITS {
                assert!(Frame::decode(word ^ (1 << a) ^ (1 << b)).is_err());
                for c in b + 1..WORD_BITS {
                    assert!(Frame::decode(word ^ (1 << a) ^ (1 << b) ^ (1 << c)).is_err());
                }
            }
        }
    }

    #[test]
    fn reserved_command_and_names_parse() {
        let fields = (3u16 << 10) | (7 << 7);
        let word = (u32::from(fields) << 16) | u32::from(crc16(fields));
        assert_eq!(Frame::decode(word), Err(FrameError::ReservedCommand));
        assert_eq!("all".parse::<Address>(), Ok(Address::All));
        assert_eq!("62".parse::<Address>(), Ok(Address::Robot(62)));
        assert!("63".parse::<Address>().is_err() && "x".parse::<Address>().is_err());
        assert_eq!("Dive".parse::<BurstCommand>(), Ok(BurstCommand::Dive));
        assert!("backward".parse::<BurstCommand>().is_err());
        assert!(Address::All.includes(9) && Address::Robot(9).includes(9) && !Address::Robot(8).includes(9));
        assert_eq!((period_code(-1), period_code(17)), (7, 1));
    }
}
