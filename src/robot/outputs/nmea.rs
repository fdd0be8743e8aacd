//! NMEA 0183 over UDP: each cycle's sentences ([`crate::core::nmea`]) in one datagram, for
//! gpsd (`udp://` source), OpenCPN and Signal K.
//!
//! Input: a completed cycle's record and window. Output: one datagram to the configured
//! address, timed at the window's expected transmission (the receiver clock's UTC): RMC and GGA,
//! and with a verified fix GST and GBS. UDP needs no listener: with gpsd down the datagram is
//! simply lost.
//!
//! Under systemd the socket is the one `fishloc-nmea.socket` passes
//! ([`crate::robot::activation`]), made in the host's network namespace, so the unit keeps no
//! network of its own; run by hand, the output makes its own.

use std::net::{Ipv4Addr, Ipv6Addr, SocketAddr, UdpSocket};

use crate::core::nmea::{write_sentences, NmeaFix, Talker, TankOrigin};
use crate::robot::daemon::CycleRecord;
use crate::robot::outputs::{FixOutput, OutputError};
use crate::robot::schedule::Window;

pub struct NmeaOutput {
    socket: UdpSocket,
    /// Whether the socket is the service manager's (its local address, for [`Self::describe`]).
    passed_from: Option<SocketAddr>,
    address: SocketAddr,
    talker: Talker,
    origin: TankOrigin,
    /// The datagram, reused cycle after cycle.
    datagram: String,
}

impl NmeaOutput {
    /// A socket on an ephemeral port of `address`'s family.
    pub fn new(address: SocketAddr, talker: Talker, origin: TankOrigin) -> std::io::Result<NmeaOutput> {
        let local: SocketAddr = match address {
            SocketAddr::V4(_) => (Ipv4Addr::UNSPECIFIED, 0).into(),
            SocketAddr::V6(_) => (Ipv6Addr::UNSPECIFIED, 0).into(),
        };
        Ok(NmeaOutput {
            socket: UdpSocket::bind(local)?,
            passed_from: None,
            address,
            talker,
            origin,
            datagram: String::with_capacity(512),
        })
    }

    /// On a socket the service manager passed. It is connected to `address`: systemd watches
    /// the socket while the daemon is not running and would start the service on a datagram
    /// queued there, and a connected socket accepts datagrams from `address` alone (gpsd sends
    /// none).
    pub fn on_passed_socket(
        socket: UdpSocket,
        address: SocketAddr,
        talker: Talker,
        origin: TankOrigin,
    ) -> std::io::Result<NmeaOutput> {
        let local = socket.local_addr()?;
        if local.is_ipv4() != address.is_ipv4() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("the passed socket is bound to {local}, of another family than {address}"),
            ));
        }
        socket.connect(address)?;
        Ok(NmeaOutput {
            socket,
            passed_from: Some(local),
            address,
            talker,
            origin,
            datagram: String::with_capacity(512),
        })
    }

    fn error(&self, reason: String) -> OutputError {
        OutputError {
            output: self.describe(),
            reason,
        }
    }
}

impl FixOutput for NmeaOutput {
    fn publish(&mut self, record: &CycleRecord, window: &Window) -> Result<(), OutputError> {
        let time = window.transmission_utc().ok_or_else(|| {
            self.error(format!(
                "the transmission time {} s is not a date",
                window.transmission_local_s
            ))
        })?;
        let fix = NmeaFix::from_record(&record.fix, &self.origin);
        self.datagram.clear();
        write_sentences(&mut self.datagram, self.talker, time, &fix);
        match self.socket.send_to(self.datagram.as_bytes(), self.address) {
            // A connected socket reports an earlier datagram's ICMP "port unreachable": nobody
            // listening loses the datagram, as on an unconnected socket.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(self.error(format!("cannot send: {e}"))),
            Ok(_) => Ok(()),
        }
    }

    fn describe(&self) -> String {
        match self.passed_from {
            Some(local) => format!(
                "NMEA 0183 to udp://{} from the service manager's socket {local}",
                self.address
            ),
            None => format!("NMEA 0183 to udp://{}", self.address),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::acquisition::AcquisitionState;
    use crate::robot::daemon::{ClockRecord, CycleTiming};
    use crate::robot::fins::FinLevels;

    const ORIGIN: TankOrigin = TankOrigin {
        latitude_deg: 54.0,
        longitude_deg: 10.0,
        altitude_m: 0.0,
        heading_deg: 0.0,
    };
    const WINDOW: Window = Window {
        transmission_local_s: 1_797_558_850.0,
        opens_local_s: 1_797_558_849.5,
        period_index: 0,
    };

    /// A cycle that heard nothing.
    fn silent_cycle() -> CycleRecord {
        let fix = serde_json::from_str(r#"{"class":"FIX","schema":5,"status":"no_signal","speakers":[]}"#).unwrap();
        CycleRecord {
            fix,
            cycle: 0,
            state: AcquisitionState::Searching,
            time_utc: String::new(),
            clock: ClockRecord {
                offset_s: 0.0,
                drift_ppm: 0.0,
                correction_s: 0.0,
                window_moved: false,
                measured_offset_s: None,
                measured_sigma_s: None,
                stepped_s: 0.0,
                rejected: None,
                period_ambiguous: true,
            },
            xruns: 0,
            fins: FinLevels::default(),
            timing: CycleTiming {
                capture_ms: 0.0,
                processing_ms: 0.0,
            },
            frames_captured: None,
            track: None,
            burst: None,
        }
    }

    #[test]
    fn a_cycle_is_one_datagram_of_sentences_to_the_address() {
        let listener = UdpSocket::bind("127.0.0.1:0").unwrap();
        listener
            .set_read_timeout(Some(std::time::Duration::from_secs(10)))
            .unwrap();
        let talker = Talker::new("GP").unwrap();
        let mut output = NmeaOutput::new(listener.local_addr().unwrap(), talker, ORIGIN).unwrap();
        assert_eq!(
            output.describe(),
            format!("NMEA 0183 to udp://{}", listener.local_addr().unwrap())
        );
        let (record, window) = (silent_cycle(), WINDOW);
        output.publish(&record, &window).unwrap();
        let mut buffer = [0u8; 1024];
        let n = listener.recv(&mut buffer).unwrap();
        let text = std::str::from_utf8(&buffer[..n]).unwrap();
        assert!(text.starts_with("$GPRMC,") && text.contains("\r\n$GPGGA,"), "{text}");
        assert!(
            text.contains(",V,") && text.contains(",0,00,"),
            "a silence is no fix: {text}"
        );
        let bad = Window {
            transmission_local_s: f64::INFINITY,
            ..window
        };
        assert!(output
            .publish(&record, &bad)
            .unwrap_err()
            .to_string()
            .contains("is not a date"));
    }

    #[test]
    fn a_passed_socket_sends_from_its_own_port_and_nobody_listening_is_no_error() {
        let listener = UdpSocket::bind("127.0.0.1:0").unwrap();
        listener
            .set_read_timeout(Some(std::time::Duration::from_secs(10)))
            .unwrap();
        let passed = UdpSocket::bind("127.0.0.1:0").unwrap();
        let from = passed.local_addr().unwrap();
        let talker = Talker::new("GP").unwrap();
        let mut output = NmeaOutput::on_passed_socket(passed, listener.local_addr().unwrap(), talker, ORIGIN).unwrap();
        assert!(output
            .describe()
            .ends_with(&format!("from the service manager's socket {from}")));
        output.publish(&silent_cycle(), &WINDOW).unwrap();
        let mut buffer = [0u8; 1024];
        let (_, sender) = listener.recv_from(&mut buffer).unwrap();
        assert_eq!(sender, from, "sent from the passed socket");

        // A port nobody listens on: the ICMP refusal a connected socket reports is a lost datagram.
        let closed = UdpSocket::bind("127.0.0.1:0").unwrap();
        let nobody = closed.local_addr().unwrap();
        drop(closed);
        let passed = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut output = NmeaOutput::on_passed_socket(passed, nobody, talker, ORIGIN).unwrap();
        for _ in 0..3 {
            output.publish(&silent_cycle(), &WINDOW).unwrap();
        }

        let v6: SocketAddr = "[::1]:10110".parse().unwrap();
        let passed = UdpSocket::bind("127.0.0.1:0").unwrap();
        let wrong = NmeaOutput::on_passed_socket(passed, v6, talker, ORIGIN).err().unwrap();
        assert!(
            wrong.to_string().contains("of another family than [::1]:10110"),
            "{wrong}"
        );
    }
}
