//! The `[chrony]` section: the acoustic clock offered to chrony as a reference clock (its SOCK
//! protocol, [`crate::robot::outputs::chrony`]). The whole section is optional: without it
//! nothing is sent, and configurations written before it load as they did.

use serde::{Deserialize, Serialize};

use super::check::{positive, Invalid};

/// Room in a `sockaddr_un` for the path (108 bytes on Linux, less the terminating NUL).
const MAX_SOCKET_PATH_BYTES: usize = 107;
/// The largest 1-sigma that may be allowed through (s): chrony's own "this source is far
/// off" distance (`maxdistance`, 3 s by default) is far beyond anything worth sending, and an
/// acoustic offset worse than 10 ms says the fix went wrong.
const MAX_SIGMA_LIMIT_S: f64 = 0.01;

/// Where and what the daemon sends chrony.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChronyConfig {
    /// chrony's `refclock SOCK` socket, an absolute path (chronyd creates it).
    pub socket: String,
    /// A measured offset whose 1-sigma (s, from the fix's clock-bias variance) is above this
    /// is not sent: chrony's SOCK samples carry no error of their own, so chrony.conf's
    /// `precision` states this bound for all of them.
    pub max_sigma_s: f64,
}

pub(super) fn validate(chrony: &ChronyConfig) -> Result<(), Invalid> {
    let socket = &chrony.socket;
    if !socket.starts_with('/') {
        return Err(Invalid::new(
            "chrony.socket",
            format!("`{socket}` is not an absolute path (chrony.conf's `refclock SOCK` path)"),
        ));
    }
    if socket.len() > MAX_SOCKET_PATH_BYTES || socket.contains('\0') {
        return Err(Invalid::new(
            "chrony.socket",
            format!(
                "a Unix socket path is at most {MAX_SOCKET_PATH_BYTES} bytes without NUL; this one has {}",
                socket.len()
            ),
        ));
    }
    positive("chrony.max_sigma_s", chrony.max_sigma_s)?;
    if chrony.max_sigma_s > MAX_SIGMA_LIMIT_S {
        return Err(Invalid::new(
            "chrony.max_sigma_s",
            format!(
                "{} s is above {MAX_SIGMA_LIMIT_S} s: such an offset is no time source",
                chrony.max_sigma_s
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::refused;
    use super::super::{Config, DEFAULT_TOML};

    fn with_chrony(section: &str) -> String {
        format!("{DEFAULT_TOML}\n[chrony]\n{section}\n")
    }

    #[test]
    fn chrony_section_is_optional_parses_and_is_validated() {
        assert!(
            Config::default().chrony.is_none(),
            "the template sends nothing to chrony"
        );
        let config = Config::from_toml_str(
            &with_chrony("socket = \"/run/chrony.fishloc.sock\"\nmax_sigma_s = 0.0002"),
            "t",
        )
        .unwrap();
        let chrony = config.chrony.unwrap();
        assert_eq!(
            (chrony.socket.as_str(), chrony.max_sigma_s),
            ("/run/chrony.fishloc.sock", 0.0002)
        );
        for (section, says) in [
            ("socket = \"fishloc.sock\"\nmax_sigma_s = 0.0002", "chrony.socket"),
            ("socket = \"\"\nmax_sigma_s = 0.0002", "chrony.socket"),
            (
                &format!("socket = \"/{}\"\nmax_sigma_s = 0.0002", "a".repeat(107)),
                "at most 107 bytes",
            ),
            (
                "socket = \"/run/chrony.fishloc.sock\"\nmax_sigma_s = 0.0",
                "chrony.max_sigma_s",
            ),
            (
                "socket = \"/run/chrony.fishloc.sock\"\nmax_sigma_s = nan",
                "chrony.max_sigma_s",
            ),
            (
                "socket = \"/run/chrony.fishloc.sock\"\nmax_sigma_s = 0.5",
                "no time source",
            ),
            ("socket = \"/run/chrony.fishloc.sock\"", "max_sigma_s"),
        ] {
            let e = refused(Config::from_toml_str(&with_chrony(section), "t"));
            assert!(e.contains(says), "{section}: {e}");
        }
    }
}
