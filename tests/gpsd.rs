//! `fishloc run` with `[nmea]` enabled, read by a real gpsd: Debian's gpsd listening on a
//! loopback UDP port (`udp://127.0.0.1:PORT`, as DEVICES= in /etc/default/gpsd would), and
//! `gpspipe -w` printing what gpsd makes of the sentences. Verified fixes must come out as TPV
//! records of mode 3 at the record's position (converted on the tangent plane) with fishloc's
//! 1-sigma errors as epx/epy/epv and in GST records; unverified fixes (four speakers, no
//! redundancy) must come out as mode 1 and no position. Without gpsd and gpspipe the tests say
//! they skip; under CI=true their absence fails. And, without gpsd, the daemon as systemd starts
//! it with fishloc-nmea.socket: sending on the socket passed to it, not on one of its own.

mod common;

use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::os::fd::AsRawFd;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use fishloc::config::DEFAULT_TOML;
use fishloc::core::nmea::{radii_of_curvature_m, TankOrigin};
use serde_json::Value;

/// How long gpsd and gpspipe get to start, and gpsd to report the last cycle: they take well
/// under a second; a miss this long is a failure, not slowness.
const PATIENCE: Duration = Duration::from_secs(20);
/// gpspipe starts at most this many times before its subscription counts as failed.
const SUBSCRIBE_TRIES: usize = 3;
const CYCLES: usize = 6;
const ORIGIN: TankOrigin = TankOrigin {
    latitude_deg: 54.3233,
    longitude_deg: -10.1228,
    altitude_m: 12.5,
    heading_deg: 30.0,
};

/// Kills and reaps a child when dropped, so a failing assertion leaves no gpsd behind.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// gpsd lives in /usr/sbin, which a user's PATH may lack.
const GPSD: &str = "/usr/sbin/gpsd";

fn installed() -> bool {
    let runs = |tool: &str| {
        Command::new(tool)
            .arg("-V")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok()
    };
    if runs(GPSD) && runs("gpspipe") {
        return true;
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("gpsd and gpspipe are required under CI (apt-get install gpsd gpsd-clients)");
    }
    eprintln!("SKIPPED: gpsd or gpspipe not found (apt-get install gpsd gpsd-clients)");
    false
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn free_tcp_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// gpsd in the foreground on `udp_port`, its clients on `control_port`; returns once it accepts.
fn start_gpsd(dir: &Path, udp_port: u16, control_port: u16) -> Reaped {
    let gpsd = Command::new(GPSD)
        .args(["-N", "-n", "-S", &control_port.to_string(), "-F"])
        .arg(dir.join("gpsd.sock"))
        .arg(format!("udp://127.0.0.1:{udp_port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("gpsd starts");
    let gpsd = Reaped(gpsd);
    let start = Instant::now();
    while TcpStream::connect(("127.0.0.1", control_port)).is_err() {
        assert!(start.elapsed() < PATIENCE, "gpsd never listened on port {control_port}");
        std::thread::sleep(Duration::from_millis(50));
    }
    gpsd
}

/// `gpspipe -w`, its lines as JSON on a channel.
fn start_gpspipe(control_port: u16) -> (Reaped, Receiver<Value>) {
    let mut pipe = Command::new("gpspipe")
        .args(["-w", &format!("127.0.0.1:{control_port}")])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("gpspipe starts");
    let stdout = pipe.stdout.take().unwrap();
    let (send, receive) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("gpspipe printed `{line}`: {e}"));
            if send.send(value).is_err() {
                break;
            }
        }
    });
    (Reaped(pipe), receive)
}

/// The next line of `class`, within PATIENCE.
fn wait_for(lines: &Receiver<Value>, class: &str, seen: &mut Vec<Value>) -> bool {
    let deadline = Instant::now() + PATIENCE;
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        match lines.recv_timeout(left) {
            Ok(v) => {
                let found = v["class"] == class;
                seen.push(v);
                if found {
                    return true;
                }
            }
            Err(_) => return false,
        }
    }
    false
}

/// The template with `[nmea]` on to `udp_port` at [`ORIGIN`] and, with `fifth_speaker`, a fifth
/// speaker (five observations: every fix can be verified).
fn config(udp_port: u16, fifth_speaker: bool) -> String {
    let mut text = DEFAULT_TOML
        .replacen("enabled = false", "enabled = true", 1)
        .replacen(
            "address = \"127.0.0.1:10110\"",
            &format!("address = \"127.0.0.1:{udp_port}\""),
            1,
        )
        .replacen(
            "origin_latitude_deg = 0.0",
            &format!("origin_latitude_deg = {}", ORIGIN.latitude_deg),
            1,
        )
        .replacen(
            "origin_longitude_deg = 0.0",
            &format!("origin_longitude_deg = {}", ORIGIN.longitude_deg),
            1,
        )
        .replacen(
            "origin_altitude_m = 0.0",
            &format!("origin_altitude_m = {}", ORIGIN.altitude_m),
            1,
        )
        .replacen("heading_deg = 0.0", &format!("heading_deg = {}", ORIGIN.heading_deg), 1);
    if fifth_speaker {
        let last = "position_m = [3.42, 0.0, 1.5494]\nsigma_m = 0.03\n";
        assert!(text.contains(last), "the template's fourth speaker moved");
        text = text
            .replacen(
                last,
                &format!("{last}\n[[speakers]]\nname = \"S5\"\nposition_m = [0.0, -3.4, 0.6]\nsigma_m = 0.03\n"),
                1,
            )
            .replacen("channels = 4\n# Device channel", "channels = 5\n# Device channel", 1)
            .replacen("channel_map = [0, 1, 2, 3]", "channel_map = [0, 1, 2, 3, 4]", 1);
    }
    text
}

/// What gpsd printed while the daemon ran CYCLES cycles on the simulated tank, and the daemon's
/// results log.
struct Session {
    records: Vec<Value>,
    gpsd: Vec<Value>,
}

fn session(fifth_speaker: bool, enough: impl Fn(&[Value], &[Value]) -> bool) -> Session {
    let dir = tempfile::tempdir().unwrap();
    let (udp_port, control_port) = (free_udp_port(), free_tcp_port());
    let _gpsd = start_gpsd(dir.path(), udp_port, control_port);
    // WATCH answers the subscription: from here on gpsd reports to gpspipe. A gpspipe that
    // connects while a loaded machine's gpsd is still starting up can exit at once (seen once
    // in a full test run at load 4); a client tries again, and so does this one.
    let mut seen = Vec::new();
    let (_pipe, lines) = (0..SUBSCRIBE_TRIES)
        .find_map(|_| {
            let (pipe, lines) = start_gpspipe(control_port);
            wait_for(&lines, "WATCH", &mut seen).then_some((pipe, lines))
        })
        .unwrap_or_else(|| panic!("gpspipe never subscribed in {SUBSCRIBE_TRIES} tries: {seen:?}"));
    let config_path = dir.path().join("fishloc.toml");
    std::fs::write(&config_path, config(udp_port, fifth_speaker)).unwrap();
    let results = dir.path().join("results.jsonl");
    let out = common::fishloc()
        .args(sim_run(&config_path, &results))
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "fishloc run: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("NMEA"), "a publish failed: {stderr}");
    let records: Vec<Value> = std::fs::read_to_string(&results)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(records.len(), CYCLES);
    let deadline = Instant::now() + PATIENCE;
    while !enough(&records, &seen) {
        let Some(left) = deadline.checked_duration_since(Instant::now()) else {
            break;
        };
        match lines.recv_timeout(left) {
            Ok(v) => seen.push(v),
            Err(_) => break,
        }
    }
    Session { records, gpsd: seen }
}

fn class<'a>(lines: &'a [Value], class: &'a str) -> impl Iterator<Item = &'a Value> + 'a {
    lines.iter().filter(move |v| v["class"] == class)
}

/// A record's or a report's time, in centiseconds (the sentences' resolution).
fn centis(time: &Value) -> i64 {
    let t = chrono::DateTime::parse_from_rfc3339(time.as_str().unwrap()).unwrap();
    (t.timestamp_millis() as f64 / 10.0).round() as i64
}

fn number(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("no `{key}` in {v}"))
}

fn tank_position(record: &Value) -> [f64; 3] {
    let p = record["position_m"].as_array().unwrap();
    [0, 1, 2].map(|i| p[i].as_f64().unwrap())
}

/// Expected (north, east, up) 1-sigmas of a record.
fn sigmas(record: &Value) -> [f64; 3] {
    let s = &record["error_m"]["sigma"];
    let (n, e) = ORIGIN.north_east_sigma_m(s[0].as_f64().unwrap(), s[1].as_f64().unwrap());
    [n, e, s[2].as_f64().unwrap()]
}

#[test]
fn gpsd_reports_verified_fixes_at_their_position_with_fishlocs_errors() {
    if !installed() {
        return;
    }
    // Done once gpsd has reported the last cycle, with its errors.
    let last_reported = |records: &[Value], seen: &[Value]| {
        let last = centis(&records[CYCLES - 1]["time_utc"]);
        class(seen, "TPV").any(|t| t.get("epx").is_some() && t.get("time").is_some_and(|v| centis(v) == last))
    };
    let s = session(true, last_reported);
    for r in &s.records {
        assert!(
            r["status"] == "fix" && r["verified"] == true,
            "the fifth speaker verifies: {r}"
        );
    }
    let record_at = |time: &Value| s.records.iter().find(|r| centis(&r["time_utc"]) == centis(time));
    let mut with_errors = 0;
    for tpv in class(&s.gpsd, "TPV") {
        // gpsd's first report may be RMC's 2D, before it has learnt which sentence ends a cycle.
        assert!(
            tpv["mode"] == 3 || tpv["mode"] == 2,
            "every cycle a verified fix: {tpv}"
        );
        let Some(time) = tpv.get("time") else { continue };
        let record = record_at(time).unwrap_or_else(|| panic!("a TPV of no cycle: {tpv}"));
        let expected = ORIGIN.geodetic(tank_position(record));
        let (m, n) = radii_of_curvature_m(expected.latitude_deg);
        let north_m = (number(tpv, "lat") - expected.latitude_deg).to_radians() * m;
        let east_m =
            (number(tpv, "lon") - expected.longitude_deg).to_radians() * n * expected.latitude_deg.to_radians().cos();
        assert!(
            north_m.hypot(east_m) < 1e-3,
            "{tpv} is {north_m} m N, {east_m} m E of {expected:?}"
        );
        if tpv.get("altMSL").is_some() {
            assert!(
                (number(tpv, "altMSL") - expected.altitude_m).abs() < 1e-3,
                "{tpv} vs {expected:?}"
            );
        }
        if tpv.get("epx").is_some() {
            let [sn, se, su] = sigmas(record);
            for (key, want) in [("epy", sn), ("epx", se), ("epv", su)] {
                assert!((number(tpv, key) - want).abs() < 1.5e-3, "{key} of {tpv}: want {want}");
            }
            with_errors += 1;
        }
    }
    assert!(
        with_errors >= CYCLES - 1,
        "{with_errors} of {CYCLES} cycles with gpsd's errors: {:?}",
        s.gpsd
    );
    let mut gst_count = 0;
    for gst in class(&s.gpsd, "GST") {
        let record = record_at(&gst["time"]).unwrap_or_else(|| panic!("a GST of no cycle: {gst}"));
        let [sn, se, su] = sigmas(record);
        for (key, want) in [("lat", sn), ("lon", se), ("alt", su), ("rms", 0.03)] {
            assert!((number(gst, key) - want).abs() < 1.5e-3, "{key} of {gst}: want {want}");
        }
        gst_count += 1;
    }
    assert!(
        gst_count >= CYCLES - 1,
        "{gst_count} GST of {CYCLES} cycles: {:?}",
        s.gpsd
    );
    println!("gpsd: {with_errors} TPV with errors and {gst_count} GST of {CYCLES} cycles");
}

#[test]
fn gpsd_shows_no_fix_while_nothing_verifies_the_fixes() {
    if !installed() {
        return;
    }
    let reports = |_: &[Value], seen: &[Value]| class(seen, "TPV").count() >= CYCLES - 1;
    let s = session(false, reports);
    for r in &s.records {
        assert!(
            r["status"] == "fix" && r["verified"] == false,
            "four speakers cannot verify: {r}"
        );
    }
    let tpvs: Vec<&Value> = class(&s.gpsd, "TPV").collect();
    assert!(
        tpvs.len() >= CYCLES - 1,
        "gpsd reported {} of {CYCLES} cycles: {:?}",
        tpvs.len(),
        s.gpsd
    );
    for tpv in tpvs {
        assert_eq!(tpv["mode"], 1, "an unverified fix shown as one: {tpv}");
        assert!(tpv.get("lat").is_none() && tpv.get("lon").is_none(), "{tpv}");
    }
    assert_eq!(class(&s.gpsd, "GST").count(), 0, "no error figures without a fix");
}

/// The arguments of `fishloc run --sim`: CYCLES cycles as fast as they compute.
fn sim_run(config: &Path, results: &Path) -> Vec<std::ffi::OsString> {
    let cycles = CYCLES.to_string();
    let mut args: Vec<std::ffi::OsString> = ["run", "--sim", "--speed", "0", "--cycles", &cycles, "--config"]
        .map(Into::into)
        .into();
    args.extend([config.into(), "--results".into(), results.into()]);
    args
}

/// `fishloc run --sim` of CYCLES cycles sending `[nmea]` to `receiver`; with `passed`, as systemd
/// starts it with fishloc-nmea.socket: the socket as fd 3, LISTEN_PID (the daemon's own pid:
/// set by a shell that then execs it), LISTEN_FDS and LISTEN_FDNAMES (`listen_fds`, e.g. "1").
/// With `private_network`, inside a network namespace of its own, as `PrivateNetwork=yes` runs it.
fn run_passing(
    receiver: SocketAddr,
    passed: Option<(&UdpSocket, &str)>,
    private_network: bool,
) -> std::process::Output {
    let dir = tempfile::tempdir().unwrap();
    let config_path = dir.path().join("fishloc.toml");
    std::fs::write(&config_path, config(receiver.port(), false)).unwrap();
    let fishloc = common::fishloc();
    let mut command = if private_network {
        let mut unshare = Command::new("unshare");
        unshare.args(["--net", "sh"]);
        unshare
    } else {
        Command::new("sh")
    };
    command
        .args(["-c", r#"LISTEN_PID=$$ exec "$@""#, "sh"])
        .arg(fishloc.get_program())
        .args(fishloc.get_args())
        .args(sim_run(&config_path, &dir.path().join("results.jsonl")))
        .env("RUST_LOG", "info");
    if let Some((socket, listen_fds)) = passed {
        let fd = socket.as_raw_fd();
        command.env("LISTEN_FDS", listen_fds).env("LISTEN_FDNAMES", "nmea");
        // Between fork and exec only async-signal-safe calls: dup2 and fcntl.
        unsafe {
            command.pre_exec(move || {
                let status = if fd == 3 {
                    libc::fcntl(3, libc::F_SETFD, 0)
                } else {
                    libc::dup2(fd, 3)
                };
                if status == -1 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    command.output().unwrap()
}

#[test]
fn the_nmea_output_sends_on_the_socket_systemd_passes() {
    let receiver = UdpSocket::bind("127.0.0.1:0").unwrap();
    receiver.set_read_timeout(Some(PATIENCE)).unwrap();
    let passed = UdpSocket::bind("127.0.0.1:0").unwrap();
    let passed_from = passed.local_addr().unwrap();
    let senders = |out: &std::process::Output| {
        assert!(
            out.status.success(),
            "fishloc run: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let mut buffer = [0u8; 2048];
        (0..CYCLES)
            .map(|_| {
                let (n, from) = receiver.recv_from(&mut buffer).expect("a datagram every cycle");
                assert!(
                    buffer[..n].starts_with(b"$GPRMC,"),
                    "{:?}",
                    String::from_utf8_lossy(&buffer[..n])
                );
                from
            })
            .collect::<Vec<_>>()
    };

    let out = run_passing(receiver.local_addr().unwrap(), Some((&passed, "1")), false);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("from the service manager's socket {passed_from}")),
        "{stderr}"
    );
    assert_eq!(
        senders(&out),
        vec![passed_from; CYCLES],
        "every datagram from the passed socket"
    );

    // Run by hand (no LISTEN_*), the daemon makes its own socket: another port.
    let out = run_passing(receiver.local_addr().unwrap(), None, false);
    let own = senders(&out);
    assert!(own.iter().all(|&from| from != passed_from && from == own[0]), "{own:?}");

    // A malformed count is a clear error, not a guess.
    let out = run_passing(receiver.local_addr().unwrap(), Some((&passed, "one")), false);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains(r#"LISTEN_FDS="one" is not a count of file descriptors"#),
        "{stderr}"
    );

    // In a network namespace of its own (the unit's PrivateNetwork=yes), whose loopback is not the
    // host's, the passed socket still reaches the host's gpsd: it was made outside.
    let private_network_possible = Command::new("unshare")
        .args(["--net", "true"])
        .status()
        .is_ok_and(|s| s.success());
    if private_network_possible {
        let out = run_passing(receiver.local_addr().unwrap(), Some((&passed, "1")), true);
        assert_eq!(
            senders(&out),
            vec![passed_from; CYCLES],
            "from a private network namespace"
        );
    } else {
        eprintln!("SKIPPED the private-network run: `unshare --net` is not permitted here (needs root)");
    }
}
