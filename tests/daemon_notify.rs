//! The systemd notify path of `fishloc run`: the binary, run as systemd would (`NOTIFY_SOCKET`
//! naming a unix datagram socket), must send READY=1 once at start, WATCHDOG=1 and then a
//! STATUS= line after every completed cycle, and STOPPING=1 at the end, in that order.

mod common;

#[test]
fn the_notify_messages_arrive_in_order_with_one_watchdog_ping_and_status_per_cycle() {
    use std::os::unix::net::UnixDatagram;
    let dir = tempfile::tempdir().unwrap();
    let socket_path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket
        .set_read_timeout(Some(std::time::Duration::from_secs(5)))
        .unwrap();
    let cycles = 4;
    let output = common::fishloc()
        .args(["run", "--sim", "--cycles", &cycles.to_string(), "--results"])
        .arg(dir.path().join("results.jsonl"))
        .env("NOTIFY_SOCKET", &socket_path)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let completed = String::from_utf8_lossy(&output.stdout)
        .lines()
        .filter(|l| l.starts_with('#'))
        .count();
    assert_eq!(completed, cycles);
    let mut messages = Vec::new();
    let mut buffer = [0u8; 4096];
    socket.set_nonblocking(true).unwrap();
    while let Ok(n) = socket.recv(&mut buffer) {
        messages.push(String::from_utf8_lossy(&buffer[..n]).trim_end().to_string());
    }
    let [ready, per_cycle @ .., stopping] = &messages[..] else {
        panic!("{messages:?}")
    };
    assert_eq!(
        (ready.as_str(), stopping.as_str()),
        ("READY=1", "STOPPING=1"),
        "{messages:?}"
    );
    assert_eq!(per_cycle.len(), 2 * cycles, "{messages:?}");
    for (cycle, pair) in per_cycle.chunks(2).enumerate() {
        assert_eq!(pair[0], "WATCHDOG=1", "{messages:?}");
        // A zero-offset run tracks from its first window.
        let status = format!("STATUS=tracking: cycle {cycle}: ");
        assert!(pair[1].starts_with(&status), "{messages:?}");
    }
}
