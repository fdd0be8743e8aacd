//! `fishloc run --sim` sending its clock samples to a real chronyd (Debian's `chrony`), which
//! must accept them: one raw sample in chronyd's `refclocks` log per cycle that may send one
//! (a verified fix, tracking, learned, not period-ambiguous), each the negative of the cycle's
//! measured offset, and the source's statistics in `chronyc sourcestats` holding samples.
//!
//! chronyd runs in the foreground with `-x` (it never touches this machine's clock), on a
//! configuration of its own in a temporary directory (no NTP port, its command socket there),
//! as the user running the test. The simulated receiver clock starts on the system clock and
//! runs in real time (`--speed 1`) with a 12.3 ms offset from the simulated transmitter and no
//! drift, on a 4 s schedule period with five speakers (so that fixes are verified), so chronyd's check that a sample is neither in its
//! future nor older than two polls applies to it as to the robot's.
//!
//! The sandbox test runs the same with the unit's sandbox where this machine allows it (root,
//! `unshare`, `setpriv`): no network (a network namespace: `PrivateNetwork=yes`), the socket's
//! directory read-only (`ProtectSystem=strict`), an unprivileged user without capabilities and
//! with no_new_privs (`User=`, `CapabilityBoundingSet=`, `NoNewPrivileges=yes`), whose group
//! chronyd's root-owned socket was handed to as the package's chrony drop-in does
//! (`systemd/chrony-fishloc-socket.conf`). systemd itself is not PID 1 here, so `systemd-run`
//! cannot start the unit; `systemd/verify.sh` checks the unit's properties.
//!
//! Without `--chrony-from-sim` a simulated run sends nothing (its clock is not the system
//! clock); that needs no chronyd.
//!
//! chronyd absent: the tests that need it say they skip; under CI=true that fails them.

mod common;

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fishloc::config::DEFAULT_TOML;

/// The simulated receiver's clock offset (s): chrony must see its negative.
const RECEIVER_AHEAD_S: f64 = 0.0123;
const CYCLES: u32 = 3;
/// The tests' refclock: poll 2 with filter 1, a filtered sample every 4 s from the last one
/// received, and a sample valid until 8 s old (2^(poll+1)); a robot's are in docs/DEPLOY.md.
const TEST_OPTIONS: &str = "refid FISH poll 2 filter 1 precision 1e-4 delay 0.002";
/// How long chronyd may take to create its socket, and to poll the last sample in (s).
const CHRONYD_WAIT: Duration = Duration::from_secs(20);

fn find_chronyd() -> Option<PathBuf> {
    let found = ["/usr/sbin/chronyd", "/sbin/chronyd", "/usr/bin/chronyd"]
        .into_iter()
        .map(PathBuf::from)
        .find(|p| p.is_file());
    if found.is_none() {
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("chronyd not found (apt-get install chrony); required under CI");
        }
        eprintln!("SKIPPED: chronyd not found (apt-get install chrony)");
    }
    found
}

fn user_name() -> String {
    let out = Command::new("id").arg("-un").output().expect("id -un");
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

/// A foreground chronyd on its own configuration; killed when dropped, also after a failure.
struct Chronyd {
    child: Child,
    dir: PathBuf,
    socket: PathBuf,
}

impl Chronyd {
    /// Starts chronyd with its files in `dir` (which must be its user's and closed to others,
    /// for its command socket) and its refclock socket at `socket` with the refclock's
    /// `options`, and waits for the socket.
    fn start(chronyd: &Path, dir: &Path, socket: &Path, options: &str) -> Chronyd {
        // Closed to others, or chronyd refuses its command socket there.
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        let conf = dir.join("chrony.conf");
        std::fs::write(
            &conf,
            format!(
                "refclock SOCK {socket} {options}\n\
                 port 0\ncmdport 0\nbindcmdaddress {dir}/chronyd.sock\npidfile {dir}/chronyd.pid\n\
                 driftfile {dir}/drift\nlogdir {dir}\nlog refclocks\n",
                dir = dir.display(),
                socket = socket.display()
            ),
        )
        .unwrap();
        let log = std::fs::File::create(dir.join("chronyd.log")).unwrap();
        // -x: never touch the clock; -d: foreground, log to stderr; -U -u: as this user
        // (root stays root, so the test dir needs no other owner).
        let child = Command::new(chronyd)
            .args(["-x", "-d", "-U", "-u", &user_name(), "-f"])
            .arg(&conf)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("cannot start chronyd");
        let mut chronyd = Chronyd {
            child,
            dir: dir.to_path_buf(),
            socket: socket.to_path_buf(),
        };
        let started = Instant::now();
        while !chronyd.socket.exists() {
            if let Some(status) = chronyd.child.try_wait().unwrap() {
                panic!("chronyd exited ({status}): {}", chronyd.log());
            }
            assert!(
                started.elapsed() < CHRONYD_WAIT,
                "no socket from chronyd: {}",
                chronyd.log()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        chronyd
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.dir.join("chronyd.log")).unwrap_or_default()
    }

    /// The raw offsets of the samples chronyd accepted from the refclock (its `refclocks` log:
    /// a sample is logged once it passed chronyd's checks and entered the filter).
    fn accepted_offsets(&self) -> Vec<f64> {
        let text = std::fs::read_to_string(self.dir.join("refclocks.log")).unwrap_or_default();
        // Date, time, refid, polls, leap, pulse, raw offset, cooked offset, dispersion; a
        // filtered sample has `-` for the polls.
        text.lines()
            .map(|l| l.split_whitespace().collect::<Vec<_>>())
            .filter(|f| f.len() == 9 && f[2] == "FISH" && f[3] != "-")
            .map(|f| f[6].parse().unwrap())
            .collect()
    }

    /// `chronyc -c sourcestats` for the refclock: its sample count (NP), once it has one.
    fn samples_in_sourcestats(&self) -> Option<u32> {
        let out = Command::new("chronyc")
            .arg("-h")
            .arg(self.dir.join("chronyd.sock"))
            .args(["-c", "sourcestats"])
            .output()
            .ok()?;
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        text.lines()
            .find(|l| l.starts_with("FISH,"))
            .and_then(|l| l.split(',').nth(1))
            .and_then(|np| np.parse().ok())
            .filter(|&np| np > 0)
    }
}

impl Drop for Chronyd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The template on a 4 s period with a fifth speaker (four leave no redundancy: no fix is
/// verified, and nothing may be sent), sending to chronyd at `socket`.
fn config_text(socket: &Path) -> String {
    let mut text = DEFAULT_TOML.replacen("period_s = 10.0", "period_s = 4.0", 1);
    let last = text.rfind("[[speakers]]").unwrap();
    let end = last + text[last..].find("\n\n").unwrap() + 1;
    text.insert_str(
        end,
        "\n[[speakers]]\nname = \"S5\"\nposition_m = [3.0, 0.0, 0.5]\nsigma_m = 0.03\n",
    );
    let text = text.replacen("channels = 4\n", "channels = 5\n", 1).replacen(
        "channel_map = [0, 1, 2, 3]",
        "channel_map = [0, 1, 2, 3, 4]",
        1,
    );
    format!(
        "{text}\n[chrony]\nsocket = \"{}\"\nmax_sigma_s = 0.0001\n",
        socket.display()
    )
}

fn run_args(config: &Path, results: &Path) -> Vec<String> {
    let mut args: Vec<String> = [
        "run",
        "--sim",
        "--chrony-from-sim",
        "--speed",
        "1",
        "--sim-drift-ppm",
        "0",
        "--sim-clock-offset-s",
    ]
    .map(String::from)
    .to_vec();
    args.push(RECEIVER_AHEAD_S.to_string());
    args.extend(["--cycles".to_string(), CYCLES.to_string(), "--config".to_string()]);
    args.push(config.display().to_string());
    args.push("--results".to_string());
    args.push(results.display().to_string());
    args
}

/// The measured offsets of the results log's cycles that may send chrony a sample.
fn offsets_to_send(results: &Path) -> Vec<f64> {
    std::fs::read_to_string(results)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|r| {
            r["status"] == "fix"
                && r["verified"] == true
                && r["state"] == "tracking"
                && r["clock"]["period_ambiguous"] == false
                && r["clock"].get("rejected").is_none()
        })
        .map(|r| r["clock"]["measured_offset_s"].as_f64().unwrap())
        .collect()
}

/// Checks what chronyd accepted against what the run's results log says it should have.
fn check_accepted(chronyd: &Chronyd, results: &Path) {
    let measured = offsets_to_send(results);
    assert!(
        measured.len() >= 2,
        "only {} of {CYCLES} cycles could send a sample: nothing to check",
        measured.len()
    );
    let started = Instant::now();
    let in_stats = loop {
        if let Some(np) = chronyd.samples_in_sourcestats() {
            break np;
        }
        assert!(
            started.elapsed() < CHRONYD_WAIT,
            "chronyc sourcestats shows no FISH samples; chronyd: {}",
            chronyd.log()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let accepted = chronyd.accepted_offsets();
    assert_eq!(
        accepted.len(),
        measured.len(),
        "samples accepted {accepted:?}, cycles that may send {measured:?}; chronyd: {}",
        chronyd.log()
    );
    for (got, measured) in accepted.iter().zip(&measured) {
        // chronyd's log keeps 7 significant digits.
        assert!(
            (got + measured).abs() < 1e-8,
            "chrony saw {got} s for a measured {measured} s"
        );
        assert!(
            (got + RECEIVER_AHEAD_S).abs() < 2e-4,
            "chrony saw {got} s, not -{RECEIVER_AHEAD_S} s"
        );
    }
    eprintln!(
        "chronyd accepted {} samples ({accepted:?}); sourcestats NP {in_stats}",
        accepted.len()
    );
}

#[test]
fn chronyd_accepts_the_daemons_clock_samples() {
    let Some(chronyd_bin) = find_chronyd() else { return };
    let dir = tempfile::tempdir().unwrap();
    let chronyd = Chronyd::start(&chronyd_bin, dir.path(), &dir.path().join("fishloc.sock"), TEST_OPTIONS);
    let config = dir.path().join("fishloc.toml");
    std::fs::write(&config, config_text(&chronyd.socket)).unwrap();
    let results = dir.path().join("results.jsonl");
    let output = common::fishloc().args(run_args(&config, &results)).output().unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    check_accepted(&chronyd, &results);
}

#[test]
fn chronyd_takes_the_refclock_line_docs_deploy_gives() {
    let Some(chronyd_bin) = find_chronyd() else { return };
    let deploy = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/DEPLOY.md")).unwrap();
    let prefix = "refclock SOCK /run/chrony.fishloc.sock ";
    let line = deploy
        .lines()
        .find(|l| l.starts_with(prefix))
        .expect("DEPLOY.md's refclock line");
    let dir = tempfile::tempdir().unwrap();
    // An option chronyd does not take is a fatal error at start, before the socket.
    let chronyd = Chronyd::start(
        &chronyd_bin,
        dir.path(),
        &dir.path().join("fishloc.sock"),
        &line[prefix.len()..],
    );
    drop(chronyd);
}

#[test]
fn a_simulated_clock_sends_chrony_nothing_unless_asked() {
    use std::os::unix::net::UnixDatagram;

    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("fishloc.sock");
    let chronyd = UnixDatagram::bind(&socket).unwrap();
    chronyd.set_nonblocking(true).unwrap();
    let config = dir.path().join("fishloc.toml");
    std::fs::write(&config, config_text(&socket)).unwrap();
    let results = dir.path().join("results.jsonl");
    let run = |flags: &[&str]| {
        let output = common::fishloc()
            .args(["run", "--sim", "--cycles", "2", "--config"])
            .arg(&config)
            .arg("--results")
            .arg(&results)
            .args(flags)
            .output()
            .unwrap();
        assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
        String::from_utf8_lossy(&output.stderr).to_string()
    };
    let mut buf = [0u8; 64];
    let stderr = run(&[]);
    assert!(stderr.contains("[chrony] ignored"), "{stderr}");
    assert!(
        chronyd.recv(&mut buf).is_err(),
        "a simulated clock's sample reached chrony"
    );
    let stderr = run(&["--chrony-from-sim"]);
    assert!(stderr.contains("the simulated clock's time samples to"), "{stderr}");
    let len = chronyd
        .recv(&mut buf)
        .expect("--chrony-from-sim sends the simulated clock's samples");
    assert_eq!(len, if cfg!(target_pointer_width = "64") { 40 } else { 32 });
}

/// Whether this machine can build the sandbox: root, with `unshare` and `setpriv`.
fn sandbox_possible() -> Result<(), String> {
    if user_name() != "root" {
        return Err("not root: cannot make namespaces or switch users".into());
    }
    for tool in ["unshare", "setpriv"] {
        let ok = Command::new(tool)
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success());
        if !ok {
            return Err(format!("no `{tool}` (util-linux)"));
        }
    }
    let probe = Command::new("unshare")
        .args(["--net", "--mount", "--propagation", "private", "true"])
        .status();
    if !probe.is_ok_and(|s| s.success()) {
        return Err("`unshare --net --mount` is not permitted here".into());
    }
    Ok(())
}

#[test]
fn chronyd_accepts_them_from_inside_the_units_sandbox() {
    let Some(chronyd_bin) = find_chronyd() else { return };
    if let Err(why) = sandbox_possible() {
        // Only the sandbox is missing: the samples themselves are checked by the test above.
        eprintln!("SKIPPED: the unit's sandbox cannot be built here: {why}");
        return;
    }
    let (uid, gid) = (65534, 65534); // nobody, nogroup: the unit's `User=fishloc` stand-in
    let dir = tempfile::tempdir().unwrap();
    // Others may pass through the test's directory; chronyd's own files (its command socket)
    // stay closed to them; the refclock socket is in a directory like /run.
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o711)).unwrap();
    let (chronyd_dir, run) = (dir.path().join("chronyd"), dir.path().join("run"));
    std::fs::create_dir(&chronyd_dir).unwrap();
    std::fs::create_dir(&run).unwrap();
    std::fs::set_permissions(&run, std::fs::Permissions::from_mode(0o755)).unwrap();
    let socket = run.join("chrony.fishloc.sock");
    let chronyd = Chronyd::start(&chronyd_bin, &chronyd_dir, &socket, TEST_OPTIONS);
    // chronyd made the socket as root, writable by root alone: the package's drop-in hands it
    // to the daemon's group (here before the daemon starts, as ExecStartPost= does).
    std::os::unix::fs::chown(&socket, None, Some(gid)).unwrap();
    std::fs::set_permissions(&socket, std::fs::Permissions::from_mode(0o660)).unwrap();

    // The StateDirectory stand-in, the daemon's own; the config readable.
    let state = dir.path().join("state");
    std::fs::create_dir(&state).unwrap();
    std::os::unix::fs::chown(&state, Some(uid), Some(gid)).unwrap();
    let config = dir.path().join("fishloc.toml");
    std::fs::write(&config, config_text(&socket)).unwrap();
    std::fs::set_permissions(&config, std::fs::Permissions::from_mode(0o644)).unwrap();
    let results = state.join("results.jsonl");

    // In new network and mount namespaces, the socket's directory bound read-only, then the
    // daemon as an unprivileged user with no capabilities and no_new_privs.
    let script = r#"mount --bind "$1" "$1" && mount -o remount,bind,ro "$1" && shift &&
        exec setpriv --reuid="$1" --regid="$2" --clear-groups --no-new-privs --bounding-set=-all \
            --inh-caps=-all -- "${@:3}""#;
    let runner = std::env::var("FISHLOC_TEST_RUNNER").unwrap_or_default();
    let mut command = Command::new("unshare");
    command
        .args([
            "--net",
            "--mount",
            "--propagation",
            "private",
            "bash",
            "-c",
            script,
            "sandbox",
        ])
        .arg(&run)
        .args([uid.to_string(), gid.to_string()])
        .args(runner.split_whitespace())
        .arg(env!("CARGO_BIN_EXE_fishloc"))
        .args(run_args(&config, &results));
    let output = command.output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let failed = stderr.lines().any(|l| l.contains("cycle") && l.contains("chrony SOCK"));
    assert!(!failed, "the daemon could not send: {stderr}");
    check_accepted(&chronyd, &results);
}
