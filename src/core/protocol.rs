//! The protocol's values that the core and the robot share: what a command asks of the fins.
//!
//! Input: none (plain values). Output: [`FinCommand`] (what a command chirp means) and [`Fin`]
//! (which fin it drives); the robot's fin state machine turns them into pin levels.

use std::fmt;

/// What a command chirp asks the fish to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FinCommand {
    Forward,
    Left,
    Right,
}

impl FinCommand {
    /// Whether this command drives `fin`.
    pub fn drives(self, fin: Fin) -> bool {
        match fin {
            Fin::Tail => true,
            Fin::Left => self == FinCommand::Left,
            Fin::Right => self == FinCommand::Right,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fin {
    Tail,
    Left,
    Right,
}

impl Fin {
    pub const ALL: [Fin; 3] = [Fin::Tail, Fin::Left, Fin::Right];
}

impl fmt::Display for Fin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Fin::Tail => "tail",
            Fin::Left => "left",
            Fin::Right => "right",
        })
    }
}
