//! Crash safety of the results log: `fishloc run --sim` killed with SIGKILL at random points
//! while it writes, many times over the same log. Afterwards every line must parse, and every
//! line present after one run must still be there, in order, after all later runs (a torn tail
//! may be cut, an accepted line never lost).

mod common;

use std::time::Duration;

fn line_count(path: &std::path::Path) -> usize {
    std::fs::read(path).map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count())
}

#[test]
fn sigkill_never_tears_or_loses_a_line() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("results.jsonl");
    let mut state = 0x5eed_u64;
    let mut snapshots: Vec<Vec<String>> = Vec::new();
    for round in 0..20 {
        let mut child = common::fishloc()
            .args(["run", "--sim", "--cycles", "1000000", "--results"])
            .arg(&log)
            .env("RUST_LOG", "error")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        // Once it is writing (start-up takes a while in a debug build), kill it at a random point.
        let before = line_count(&log);
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        while line_count(&log) <= before && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        std::thread::sleep(Duration::from_millis((state >> 33) % 300));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        // Whole lines only count: a torn tail is what the next open cuts off.
        let whole: Vec<String> = text
            .split_inclusive('\n')
            .filter(|l| l.ends_with('\n'))
            .map(str::to_string)
            .collect();
        for (i, line) in whole.iter().enumerate() {
            let v: serde_json::Value = serde_json::from_str(line)
                .unwrap_or_else(|e| panic!("round {round}, line {i} does not parse ({e}): {line:?}"));
            assert_eq!(v["class"], "FIX", "round {round}, line {i}");
        }
        if let Some(previous) = snapshots.last() {
            assert!(
                whole.len() >= previous.len(),
                "round {round}: lines lost ({} < {})",
                whole.len(),
                previous.len()
            );
            assert_eq!(
                &whole[..previous.len()],
                &previous[..],
                "round {round}: earlier lines changed"
            );
        }
        snapshots.push(whole);
    }
    let total = snapshots.last().map_or(0, Vec::len);
    assert!(total >= 20, "the daemon wrote only {total} lines in 20 runs");
}

/// A one-shot command whose reader has gone (`fishloc locate REC | head`) ends on SIGPIPE as Unix
/// tools do: no panic, nothing on stderr about a failed print.
#[test]
fn a_closed_pipe_ends_a_one_shot_command_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let golden = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/fix_s16.wav");
    let mut child = common::fishloc()
        .arg("locate")
        .arg(&golden)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Closed before the locator can have printed anything: its one write meets no reader.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.signal(), Some(libc::SIGPIPE), "{:?}: {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
}
