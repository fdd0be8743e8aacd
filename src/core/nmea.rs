//! NMEA 0183: a FIX record → the sentences gpsd and chart plotters read (RMC, GGA, GST, GBS).
//!
//! Input: a [`FixRecord`], the time it stands for (UTC) and a [`TankOrigin`]: where the tank's
//! origin lies on the WGS 84 ellipsoid and which way its +x axis points. Output: the sentences,
//! each `$...*hh\r\n` with its checksum, appended to a string.
//!
//! Tank positions become latitude, longitude and altitude on the local tangent plane at the
//! origin (east, north, up scaled by the ellipsoid's radii of curvature there). Against the
//! exact conversion through Earth-centred coordinates this is off by less than 0.1 mm anywhere
//! within 10 m of the origin, up to 80° of latitude (the unit tests measure it): nothing next to
//! a fix's centimetres.
//!
//! Only a verified fix is sent as one: a fix that no residual test could check (four
//! observations, no redundancy), a rejection and a silence all go out as "no fix" (GGA quality
//! 0, RMC status V, no position), which gpsd reports as mode 1 and plotters as a lost fix, so a
//! reader never keeps showing a position fishloc does not vouch for. Error figures go in GST and
//! GBS, 1-sigma in metres as NMEA defines them; gpsd turns GBS into its TPV's `epx`, `epy` and
//! `epv`. GGA's HDOP is left empty: gpsd multiplies it by a GPS range error of metres into
//! `eph`, a figure a hundred times fishloc's. No GSA: it lists satellites, and gpsd would turn
//! its DOPs into GPS-scaled errors the same way.

use std::fmt::Write;

use chrono::{DateTime, Utc};

use crate::core::pipeline::Status;
use crate::core::report::FixRecord;

/// WGS 84 semi-major axis (m).
const WGS84_A: f64 = 6_378_137.0;
/// WGS 84 flattening.
const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// Units of a minute of arc that latitude and longitude are written in: 1e-7 minute is 0.19 mm.
const MINUTE_DIGITS: u64 = 10_000_000;

/// Where the tank sits on the Earth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TankOrigin {
    /// Geodetic latitude of the tank's origin (WGS 84, degrees, north positive).
    pub latitude_deg: f64,
    /// Longitude (degrees, east positive).
    pub longitude_deg: f64,
    /// Altitude of the origin above mean sea level (m), as GGA carries it.
    pub altitude_m: f64,
    /// True bearing of the tank's +x axis (degrees clockwise from north); +y lies 90° to its
    /// left, z is up.
    pub heading_deg: f64,
}

/// A point on the Earth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    pub latitude_deg: f64,
    /// In [-180, 180).
    pub longitude_deg: f64,
    pub altitude_m: f64,
}

impl TankOrigin {
    /// East, north and up (m) of a tank vector.
    pub fn east_north_up(&self, tank_m: [f64; 3]) -> [f64; 3] {
        let (sin, cos) = self.heading_deg.to_radians().sin_cos();
        let [x, y, z] = tank_m;
        [x * sin - y * cos, x * cos + y * sin, z]
    }

    /// The tank position `position_m` on the Earth (local tangent plane).
    pub fn geodetic(&self, position_m: [f64; 3]) -> Geodetic {
        let [east, north, up] = self.east_north_up(position_m);
        let (meridian, prime_vertical) = radii_of_curvature_m(self.latitude_deg);
        let latitude = self.latitude_deg.to_radians();
        let h = self.altitude_m;
        let longitude_deg = self.longitude_deg + (east / ((prime_vertical + h) * latitude.cos())).to_degrees();
        Geodetic {
            latitude_deg: self.latitude_deg + (north / (meridian + h)).to_degrees(),
            longitude_deg: (longitude_deg + 180.0).rem_euclid(360.0) - 180.0,
            altitude_m: h + up,
        }
    }

    /// 1-sigma north and east errors (m) from the tank's x and y 1-sigmas. The record has no
    /// x-y correlation, so this is the bound |cos| sigma_x + |sin| sigma_y that holds whatever
    /// it is: exact for a heading on a multiple of 90°, up to 41 % more between.
    pub fn north_east_sigma_m(&self, sigma_x_m: f64, sigma_y_m: f64) -> (f64, f64) {
        let (sin, cos) = self.heading_deg.to_radians().sin_cos();
        let (sin, cos) = (sin.abs(), cos.abs());
        (cos * sigma_x_m + sin * sigma_y_m, sin * sigma_x_m + cos * sigma_y_m)
    }
}

/// The ellipsoid's meridian and prime-vertical radii of curvature (m) at a latitude.
pub fn radii_of_curvature_m(latitude_deg: f64) -> (f64, f64) {
    let e2 = WGS84_F * (2.0 - WGS84_F);
    let w2 = 1.0 - e2 * latitude_deg.to_radians().sin().powi(2);
    (WGS84_A * (1.0 - e2) / (w2 * w2.sqrt()), WGS84_A / w2.sqrt())
}

/// The two letters before a sentence's name ("GP": GPS, what every reader accepts).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Talker([u8; 2]);

impl Talker {
    /// Two ASCII capital letters, else `None`.
    pub fn new(text: &str) -> Option<Talker> {
        match *text.as_bytes() {
            [a, b] if a.is_ascii_uppercase() && b.is_ascii_uppercase() => Some(Talker([a, b])),
            _ => None,
        }
    }

    fn as_str(&self) -> &str {
        std::str::from_utf8(&self.0).expect("two ASCII letters")
    }
}

/// What a record lets a reader be told.
#[derive(Debug, Clone, PartialEq)]
pub enum NmeaFix {
    /// A verified fix with its error estimate.
    Position {
        position: Geodetic,
        speakers_used: usize,
        /// 1-sigma errors (m).
        sigma_north_m: f64,
        sigma_east_m: f64,
        sigma_up_m: f64,
        /// RMS of the used pseudoranges' 1-sigmas (m), when the record has them.
        range_sigma_rms_m: Option<f64>,
    },
    /// Anything else: no position is sent.
    NoFix,
}

impl NmeaFix {
    /// A verified fix with a position and an error estimate is a fix; nothing else is.
    pub fn from_record(record: &FixRecord, origin: &TankOrigin) -> NmeaFix {
        let (Status::Fix, Some(true), Some(position_m), Some(error)) =
            (record.status, record.verified, record.position_m, &record.error_m)
        else {
            return NmeaFix::NoFix;
        };
        let used: Vec<f64> = record
            .speakers
            .iter()
            .filter(|s| s.used)
            .filter_map(|s| s.sigma_m)
            .collect();
        let speakers_used = record.speakers.iter().filter(|s| s.used).count();
        let (sigma_north_m, sigma_east_m) = origin.north_east_sigma_m(error.sigma[0], error.sigma[1]);
        NmeaFix::Position {
            position: origin.geodetic(position_m),
            speakers_used,
            sigma_north_m,
            sigma_east_m,
            sigma_up_m: error.sigma[2],
            range_sigma_rms_m: (!used.is_empty() && used.len() == speakers_used)
                .then(|| (used.iter().map(|s| s * s).sum::<f64>() / used.len() as f64).sqrt()),
        }
    }
}

/// Appends RMC and GGA, and with a fix GST and GBS, for `fix` at `time` (rounded to 10 ms).
/// RMC comes first: its date lets gpsd date the GGA of the very first cycle.
pub fn write_sentences(out: &mut String, talker: Talker, time: DateTime<Utc>, fix: &NmeaFix) {
    let centis = (time.timestamp_millis() as f64 / 10.0).round() as i64;
    let time = DateTime::from_timestamp_millis(centis * 10).unwrap_or(time);
    let hms = format!("{}.{:02}", time.format("%H%M%S"), centis.rem_euclid(100));
    let date = time.format("%d%m%y");
    match fix {
        NmeaFix::NoFix => {
            sentence(out, talker, format_args!("RMC,{hms},V,,,,,,,{date},,,N"));
            sentence(out, talker, format_args!("GGA,{hms},,,,,0,00,,,M,,M,,"));
        }
        NmeaFix::Position {
            position,
            speakers_used,
            sigma_north_m,
            sigma_east_m,
            sigma_up_m,
            range_sigma_rms_m,
        } => {
            let lat = angle(position.latitude_deg, 2, 'N', 'S');
            let lon = angle(position.longitude_deg, 3, 'E', 'W');
            // No speed or course: nothing measures them, and 0 would claim the fish is still.
            sentence(out, talker, format_args!("RMC,{hms},A,{lat},{lon},,,{date},,,A"));
            let (alt, used) = (position.altitude_m, (*speakers_used).min(99));
            sentence(
                out,
                talker,
                format_args!("GGA,{hms},{lat},{lon},1,{used:02},,{alt:.3},M,,M,,"),
            );
            let rms = range_sigma_rms_m.map(|v| format!("{v:.4}")).unwrap_or_default();
            let (n, e, u) = (sigma_north_m, sigma_east_m, sigma_up_m);
            // The error ellipse's axes and orientation need the x-y correlation: left empty.
            sentence(out, talker, format_args!("GST,{hms},{rms},,,,{n:.4},{e:.4},{u:.4}"));
            sentence(out, talker, format_args!("GBS,{hms},{n:.4},{e:.4},{u:.4},,,,"));
        }
    }
}

/// `$<talker><body>*hh\r\n`; hh is the XOR of every byte between `$` and `*`.
fn sentence(out: &mut String, talker: Talker, body: std::fmt::Arguments) {
    let start = out.len();
    out.push('$');
    out.push_str(talker.as_str());
    write!(out, "{body}").expect("writing to a String");
    let sum = checksum(&out[start + 1..]);
    write!(out, "*{sum:02X}\r\n").expect("writing to a String");
}

/// The XOR of the bytes of a sentence's body (between `$` and `*`).
pub fn checksum(body: &str) -> u8 {
    body.bytes().fold(0, |sum, b| sum ^ b)
}

/// `dd[d]mm.mmmmmmm,H`: degrees on `degree_digits` digits, minutes to 1e-7 (carried, so never
/// 60), the hemisphere letter.
fn angle(deg: f64, degree_digits: usize, positive: char, negative: char) -> String {
    let units = (deg.abs() * 60.0 * MINUTE_DIGITS as f64).round() as u64;
    let per_degree = 60 * MINUTE_DIGITS;
    let (degrees, rest) = (units / per_degree, units % per_degree);
    let (minutes, fraction) = (rest / MINUTE_DIGITS, rest % MINUTE_DIGITS);
    let hemisphere = if deg < 0.0 && units > 0 { negative } else { positive };
    format!("{degrees:0degree_digits$}{minutes:02}.{fraction:07},{hemisphere}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::report::{ErrorRecord, SpeakerRecord};

    /// Exact geodetic → Earth-centred (m).
    fn ecef(latitude_deg: f64, longitude_deg: f64, h: f64) -> [f64; 3] {
        let e2 = WGS84_F * (2.0 - WGS84_F);
        let (sl, cl) = latitude_deg.to_radians().sin_cos();
        let (so, co) = longitude_deg.to_radians().sin_cos();
        let n = WGS84_A / (1.0 - e2 * sl * sl).sqrt();
        [(n + h) * cl * co, (n + h) * cl * so, (n * (1.0 - e2) + h) * sl]
    }

    /// Exact Earth-centred → geodetic, iterated to convergence.
    fn geodetic(p: [f64; 3]) -> (f64, f64, f64) {
        let e2 = WGS84_F * (2.0 - WGS84_F);
        let r = p[0].hypot(p[1]);
        let mut lat = p[2].atan2(r * (1.0 - e2));
        let mut h = 0.0;
        for _ in 0..20 {
            let n = WGS84_A / (1.0 - e2 * lat.sin().powi(2)).sqrt();
            h = r / lat.cos() - n;
            lat = p[2].atan2(r * (1.0 - e2 * n / (n + h)));
        }
        (lat.to_degrees(), p[1].atan2(p[0]).to_degrees(), h)
    }

    /// The point `enu` metres east, north and up of `o`, exactly: along the tangent plane's
    /// axes in Earth-centred coordinates, then back to geodetic.
    fn exact(o: &TankOrigin, enu: [f64; 3]) -> (f64, f64, f64) {
        let (sl, cl) = o.latitude_deg.to_radians().sin_cos();
        let (so, co) = o.longitude_deg.to_radians().sin_cos();
        let [e, n, u] = enu;
        let c = ecef(o.latitude_deg, o.longitude_deg, o.altitude_m);
        geodetic([
            c[0] - so * e - sl * co * n + cl * co * u,
            c[1] + co * e - sl * so * n + cl * so * u,
            c[2] + cl * n + sl * u,
        ])
    }

    #[test]
    fn the_tangent_plane_is_within_a_tenth_of_a_millimetre_of_the_exact_conversion_over_10_m() {
        let mut worst = 0.0f64;
        for latitude_deg in [-80.0, -33.9, 0.0, 12.5, 54.3, 80.0] {
            for longitude_deg in [-179.99999, -70.0, 0.0, 10.1, 179.99999] {
                for altitude_m in [-400.0, 0.0, 3000.0] {
                    let origin = TankOrigin {
                        latitude_deg,
                        longitude_deg,
                        altitude_m,
                        heading_deg: 0.0,
                    };
                    for k in 0..16 {
                        let bearing = f64::from(k) * 22.5_f64.to_radians();
                        let enu = [10.0 * bearing.sin(), 10.0 * bearing.cos(), f64::from(k % 3) - 1.0];
                        let (lat, lon, h) = exact(&origin, enu);
                        // The tank point that lands on enu with heading 0: x north, y west.
                        let got = origin.geodetic([enu[1], -enu[0], enu[2]]);
                        let (m, n) = radii_of_curvature_m(lat);
                        let dlon = (got.longitude_deg - lon + 540.0).rem_euclid(360.0) - 180.0;
                        let north_m = (got.latitude_deg - lat).to_radians() * m;
                        let east_m = dlon.to_radians() * n * lat.to_radians().cos();
                        let error = north_m.hypot(east_m).hypot(got.altitude_m - h);
                        worst = worst.max(error);
                    }
                }
            }
        }
        println!("worst tangent-plane error over 10 m: {:.1} um", worst * 1e6);
        assert!(worst < 1e-4, "{worst} m");
        assert!(
            worst > 1e-7,
            "the comparison must see the plane's curvature ({worst} m)"
        );
    }

    #[test]
    fn the_heading_turns_the_tank_axes_onto_the_compass() {
        let east = |heading_deg: f64, tank: [f64; 3]| {
            TankOrigin {
                latitude_deg: 0.0,
                longitude_deg: 0.0,
                altitude_m: 0.0,
                heading_deg,
            }
            .east_north_up(tank)
        };
        let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
        assert!(close(east(0.0, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]), "+x north");
        assert!(
            close(east(0.0, [0.0, 1.0, 0.0]), [-1.0, 0.0, 0.0]),
            "+y west of +x north"
        );
        assert!(close(east(90.0, [1.0, 0.0, 0.0]), [1.0, 0.0, 0.0]), "+x east");
        assert!(close(east(90.0, [0.0, 1.0, 2.0]), [0.0, 1.0, 2.0]), "+y north, z up");
        let o = TankOrigin {
            latitude_deg: 54.0,
            longitude_deg: 10.0,
            altitude_m: 0.0,
            heading_deg: 30.0,
        };
        let (n, e) = o.north_east_sigma_m(0.02, 0.01);
        assert!((n - (0.02 * 30f64.to_radians().cos() + 0.01 * 0.5)).abs() < 1e-12);
        assert!((e - (0.02 * 0.5 + 0.01 * 30f64.to_radians().cos())).abs() < 1e-12);
        let square = TankOrigin { heading_deg: 90.0, ..o };
        let (n, e) = square.north_east_sigma_m(0.02, 0.01);
        assert!(
            (n - 0.01).abs() < 1e-12 && (e - 0.02).abs() < 1e-12,
            "axes swapped exactly"
        );
    }

    #[test]
    fn checksums_match_published_sentences() {
        // gpsd's and NMEA references' examples, checksums as published.
        for published in [
            "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47",
            "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A",
            "$GPGST,172814.0,0.006,0.023,0.020,273.6,0.023,0.020,0.031*6A",
            "$GPGBS,082941.00,2.4,1.5,3.9,25,,-43.7,27.5*65",
        ] {
            let (body, sum) = published[1..].split_once('*').unwrap();
            assert_eq!(format!("{:02X}", checksum(body)), sum, "{published}");
        }
    }

    #[test]
    fn angles_carry_rounded_minutes_and_name_the_hemisphere() {
        assert_eq!(angle(48.1173, 2, 'N', 'S'), "4807.0380000,N");
        assert_eq!(angle(-33.5, 2, 'N', 'S'), "3330.0000000,S");
        assert_eq!(angle(-0.000_000_000_1, 3, 'E', 'W'), "00000.0000000,E");
        assert_eq!(angle(9.999_999_999_9, 3, 'E', 'W'), "01000.0000000,E");
        assert_eq!(angle(-179.5, 3, 'E', 'W'), "17930.0000000,W");
    }

    fn record() -> FixRecord {
        let speaker = |name: &str, used| SpeakerRecord {
            name: name.into(),
            heard: true,
            arrival_sample: Some(1000.0),
            pseudorange_m: Some(3.0),
            snr_db: Some(30.0),
            residual_m: Some(0.001),
            used,
            paths: Some(1),
            timing: None,
            refit_refusal: None,
            sigma_m: Some(if used { 0.004 } else { 0.5 }),
            clipped_samples: None,
        };
        FixRecord {
            class: "FIX".into(),
            schema: 5,
            file: None,
            status: Status::Fix,
            reason: None,
            reason_code: None,
            mode: Some("pseudorange".into()),
            position_m: Some([0.5, -1.0, 1.25]),
            clock_bias_s: Some(0.01),
            gdop: Some(2.0),
            pdop: Some(1.8),
            hdop: Some(1.1),
            vdop: Some(1.4),
            error_m: Some(ErrorRecord {
                sigma: [0.01, 0.02, 0.03],
                horizontal_95: 0.05,
                vertical_95: 0.06,
            }),
            residual_test: None,
            verified: Some(true),
            excluded: None,
            clipped_samples: None,
            sample_clock_ppm: None,
            sample_clock_sigma_ppm: None,
            calibration: None,
            command: None,
            burst: None,
            sound_speed: None,
            speakers: vec![
                speaker("s1", true),
                speaker("s2", true),
                speaker("s3", true),
                speaker("s4", true),
                speaker("s5", true),
                speaker("s6", false),
            ],
        }
    }

    const ORIGIN: TankOrigin = TankOrigin {
        latitude_deg: 54.5,
        longitude_deg: -10.25,
        altitude_m: -1.5,
        heading_deg: 90.0,
    };

    #[test]
    fn only_a_verified_fix_is_a_fix() {
        let fix = NmeaFix::from_record(&record(), &ORIGIN);
        let NmeaFix::Position {
            speakers_used,
            sigma_north_m,
            sigma_east_m,
            sigma_up_m,
            range_sigma_rms_m,
            ..
        } = fix
        else {
            panic!("a verified fix: {fix:?}")
        };
        assert_eq!(speakers_used, 5);
        // Heading 90°: +x east, +y north.
        assert!((sigma_north_m - 0.02).abs() < 1e-12 && (sigma_east_m - 0.01).abs() < 1e-12);
        assert_eq!(sigma_up_m, 0.03);
        assert!(
            (range_sigma_rms_m.unwrap() - 0.004).abs() < 1e-12,
            "the used speakers' only"
        );
        let unverified = FixRecord {
            verified: Some(false),
            ..record()
        };
        let rejected = FixRecord {
            status: Status::Rejected,
            ..record()
        };
        let silent = FixRecord {
            status: Status::NoSignal,
            position_m: None,
            error_m: None,
            verified: None,
            ..record()
        };
        let no_estimate = FixRecord {
            error_m: None,
            ..record()
        };
        for r in [unverified, rejected, silent, no_estimate] {
            assert_eq!(NmeaFix::from_record(&r, &ORIGIN), NmeaFix::NoFix, "{r:?}");
        }
    }

    fn time() -> DateTime<Utc> {
        DateTime::parse_from_rfc3339("2026-12-18T01:54:09.996Z")
            .unwrap()
            .with_timezone(&Utc)
    }

    #[test]
    fn a_fix_is_rmc_gga_gst_gbs_with_checksums() {
        let mut out = String::new();
        let fix = NmeaFix::from_record(&record(), &ORIGIN);
        write_sentences(&mut out, Talker::new("GP").unwrap(), time(), &fix);
        let lines: Vec<&str> = out.split_inclusive("\r\n").collect();
        assert_eq!(lines.len(), 4, "{out}");
        for line in &lines {
            let (body, sum) = line.trim_end()[1..].split_once('*').unwrap();
            assert_eq!(format!("{:02X}", checksum(body)), sum, "{line}");
            assert!(line.len() <= 82, "NMEA's longest sentence is 82 characters: {line}");
        }
        let NmeaFix::Position { position, .. } = fix else {
            unreachable!()
        };
        let lat = angle(position.latitude_deg, 2, 'N', 'S');
        let lon = angle(position.longitude_deg, 3, 'E', 'W');
        // Heading 90°: x = 0.5 m is east, y = -1 m south; a minute of arc there is 1859.3 m of
        // latitude, 1079.8 m of longitude.
        assert!(lat.starts_with("5429.99946") && lat.ends_with(",N"), "{lat}");
        assert!(lon.starts_with("01014.99953") && lon.ends_with(",W"), "{lon}");
        // 09.996 rounds up to 10.00 s; the altitude is the origin's plus z.
        assert!(
            lines[0].starts_with(&format!("$GPRMC,015410.00,A,{lat},{lon},,,181226,,,A*")),
            "{}",
            lines[0]
        );
        assert!(
            lines[1].starts_with(&format!("$GPGGA,015410.00,{lat},{lon},1,05,,-0.250,M,,M,,*")),
            "{}",
            lines[1]
        );
        assert!(
            lines[2].starts_with("$GPGST,015410.00,0.0040,,,,0.0200,0.0100,0.0300*"),
            "{}",
            lines[2]
        );
        assert!(
            lines[3].starts_with("$GPGBS,015410.00,0.0200,0.0100,0.0300,,,,*"),
            "{}",
            lines[3]
        );
    }

    #[test]
    fn no_fix_is_rmc_void_and_gga_quality_0_without_a_position() {
        let mut out = String::new();
        write_sentences(&mut out, Talker::new("II").unwrap(), time(), &NmeaFix::NoFix);
        assert_eq!(
            out,
            format!(
                "$IIRMC,015410.00,V,,,,,,,181226,,,N*{:02X}\r\n$IIGGA,015410.00,,,,,0,00,,,M,,M,,*{:02X}\r\n",
                checksum("IIRMC,015410.00,V,,,,,,,181226,,,N"),
                checksum("IIGGA,015410.00,,,,,0,00,,,M,,M,,")
            )
        );
    }

    #[test]
    fn a_talker_is_two_capital_letters() {
        assert!(Talker::new("GP").is_some() && Talker::new("GN").is_some());
        for bad in ["", "G", "gp", "GPS", "G1", "ÄÖ"] {
            assert_eq!(Talker::new(bad), None, "{bad}");
        }
    }
}
