//! The `[nmea]` section: NMEA 0183 over UDP for gpsd and chart plotters, and where the tank lies
//! on the Earth. Optional: a file without it sends none.

use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

use super::check::Invalid;
use crate::core::nmea::{Talker, TankOrigin};

/// Farthest origin latitude from the equator accepted (degrees): the tangent plane stays within
/// 0.1 mm of the exact conversion over 10 m up to there (`core::nmea`'s tests).
const MOST_LATITUDE_DEG: f64 = 80.0;
/// Lowest and highest origin altitude accepted (m above mean sea level): the Dead Sea's shore
/// to well above any lake.
const ALTITUDE_RANGE_M: (f64, f64) = (-500.0, 9000.0);

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NmeaConfig {
    /// Whether the daemon sends the sentences.
    pub enabled: bool,
    /// Where the datagrams go, `host:port` with a numeric address.
    pub address: String,
    /// The sentences' talker, two capital letters.
    pub talker: String,
    pub origin_latitude_deg: f64,
    pub origin_longitude_deg: f64,
    /// Above mean sea level (m).
    pub origin_altitude_m: f64,
    /// True bearing of the tank's +x axis (degrees, in [0, 360)).
    pub heading_deg: f64,
}

impl NmeaConfig {
    /// The destination (checked by [`validate`]).
    pub fn socket_address(&self) -> SocketAddr {
        self.address.parse().expect("nmea.address was validated")
    }

    /// The talker (checked by [`validate`]).
    pub fn talker_id(&self) -> Talker {
        Talker::new(&self.talker).expect("nmea.talker was validated")
    }

    /// The tank's place on the Earth, for the core.
    pub fn origin(&self) -> TankOrigin {
        TankOrigin {
            latitude_deg: self.origin_latitude_deg,
            longitude_deg: self.origin_longitude_deg,
            altitude_m: self.origin_altitude_m,
            heading_deg: self.heading_deg,
        }
    }
}

pub(super) fn validate(nmea: &NmeaConfig) -> Result<(), Invalid> {
    if nmea.address.parse::<SocketAddr>().is_err() {
        return Err(Invalid::new(
            "nmea.address",
            format!(
                "`{}` is not a numeric address and port (e.g. 127.0.0.1:10110)",
                nmea.address
            ),
        ));
    }
    if Talker::new(&nmea.talker).is_none() {
        return Err(Invalid::new(
            "nmea.talker",
            format!("`{}` is not two capital letters (e.g. GP)", nmea.talker),
        ));
    }
    // Toward a pole the tangent plane's east turns ever faster: it is checked to 80°.
    let latitude = nmea.origin_latitude_deg;
    let most = MOST_LATITUDE_DEG;
    if !(-most..=most).contains(&latitude) {
        return Err(Invalid::new(
            "nmea.origin_latitude_deg",
            format!("{latitude} must be within [-{most}, {most}]"),
        ));
    }
    let longitude = nmea.origin_longitude_deg;
    if !(-180.0..=180.0).contains(&longitude) {
        return Err(Invalid::new(
            "nmea.origin_longitude_deg",
            format!("{longitude} must be within [-180, 180]"),
        ));
    }
    let (low, high) = ALTITUDE_RANGE_M;
    let altitude = nmea.origin_altitude_m;
    if !(low..=high).contains(&altitude) {
        return Err(Invalid::new(
            "nmea.origin_altitude_m",
            format!("{altitude} m must be within [{low}, {high}]"),
        ));
    }
    let heading = nmea.heading_deg;
    if !(0.0..360.0).contains(&heading) {
        return Err(Invalid::new(
            "nmea.heading_deg",
            format!("{heading} must be within [0, 360)"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::testing::{edited, refused};
    use super::super::Config;

    #[test]
    fn nmea_section_is_optional_off_in_the_template_and_validated() {
        let nmea = Config::default().nmea.expect("the template documents [nmea]");
        assert!(!nmea.enabled);
        assert_eq!(nmea.socket_address().to_string(), "127.0.0.1:10110");
        let without = edited(|t| {
            let start = t.find("\n# NMEA 0183").unwrap();
            let end = start + t[start..].find("\n\n").unwrap();
            format!("{}{}", &t[..start], &t[end..])
        });
        assert!(without.unwrap().nmea.is_none(), "a file without [nmea] sends none");
        for (from, to, says) in [
            (
                "address = \"127.0.0.1:10110\"",
                "address = \"localhost:10110\"",
                "nmea.address",
            ),
            ("talker = \"GP\"", "talker = \"gps\"", "nmea.talker"),
            (
                "origin_latitude_deg = 0.0",
                "origin_latitude_deg = 90.0",
                "nmea.origin_latitude_deg",
            ),
            (
                "origin_longitude_deg = 0.0",
                "origin_longitude_deg = 181.0",
                "nmea.origin_longitude_deg",
            ),
            (
                "origin_altitude_m = 0.0",
                "origin_altitude_m = nan",
                "nmea.origin_altitude_m",
            ),
            ("heading_deg = 0.0", "heading_deg = 360.0", "nmea.heading_deg"),
        ] {
            let e = refused(edited(|t| t.replacen(from, to, 1)));
            assert!(e.contains(says), "{to}: {e}");
        }
    }
}
