//! The systemd notify path of `fishloc run`: the binary, run as systemd would (`NOTIFY_SOCKET`
//! naming a unix datagram socket), must send READY=1 once at start, WATCHDOG=1 after every
//! completed cycle and STOPPING=1 at the end, in that order.

mod common;

#[test]
fn the_sd_notify_messages_arrive_in_order_with_one_watchdog_ping_per_cycle() {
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
    let mut expected = vec!["READY=1".to_string()];
    expected.extend(std::iter::repeat_n("WATCHDOG=1".to_string(), cycles));
    expected.push("STOPPING=1".into());
    assert_eq!(messages, expected);
}
