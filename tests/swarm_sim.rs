//! Three robots in one simulated tank (issue 20): `fishloc run --sim --sim-schedule` three
//! times at once, robots 1, 2 and 3, the same transmitter schedule of bursts for each of them
//! and for all. Each must obey exactly its own bursts and the broadcast ones, and log the
//! others as heard for another robot.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Child, Command};

use fishloc::config::{Config, DEFAULT_TOML};

/// Cycles each robot runs: every address twice.
const CYCLES: usize = 8;
/// Schedule lines written from the current period on: more than the cycles, so a run that
/// starts a period or two late still finds a burst in every window.
const SCHEDULED: i64 = 16;
const ROBOTS: [u8; 3] = [1, 2, 3];

/// Period `k`'s burst: robots 1, 2, 3, then all, in turn, each with its own command.
fn scheduled(k: i64) -> (&'static str, &'static str) {
    match k.rem_euclid(4) {
        0 => ("1", "left"),
        1 => ("2", "right"),
        2 => ("3", "forward"),
        _ => ("all", "left"),
    }
}

fn spawn_robot(dir: &Path, robot: u8, schedule: &Path) -> Child {
    let template = "robot_id = 0\n";
    assert!(DEFAULT_TOML.contains(template), "the template names robot_id");
    let config = dir.join(format!("robot{robot}.toml"));
    std::fs::write(
        &config,
        DEFAULT_TOML.replace(template, &format!("robot_id = {robot}\n")),
    )
    .unwrap();
    Command::new(env!("CARGO_BIN_EXE_fishloc"))
        .arg("run")
        .arg("--config")
        .arg(&config)
        .args(["--sim", "--cycles", &CYCLES.to_string(), "--sim-schedule"])
        .arg(schedule)
        .arg("--results")
        .arg(dir.join(format!("robot{robot}.jsonl")))
        .env("RUST_LOG", "info")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// The period index of a results line's transmission: its `time_utc`, on the receiver clock
/// (a few tens of ms off the true one, the simulated run's default), in periods of `period_s`
/// from offset 0 (the template's).
fn period_of(line: &serde_json::Value, period_s: f64) -> i64 {
    let time = chrono::DateTime::parse_from_rfc3339(line["time_utc"].as_str().unwrap()).unwrap();
    (time.timestamp_millis() as f64 / 1e3 / period_s).floor() as i64
}

#[test]
fn three_robots_each_obey_only_their_own_bursts_and_the_broadcast_ones() {
    let dir = tempfile::tempdir().unwrap();
    let schedule = Config::default().schedule;
    assert_eq!(schedule.offset_s, 0.0, "periods counted from the epoch");
    let period_s = schedule.period_s;
    let now_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    let first = (now_s / period_s).floor() as i64;
    let schedule: String = (first..first + SCHEDULED)
        .map(|k| {
            let (whom, what) = scheduled(k);
            format!("{k} {whom} {what} 2\n")
        })
        .collect();
    let schedule_path = dir.path().join("schedule.txt");
    std::fs::write(&schedule_path, schedule).unwrap();

    // At once, as three fish hear one transmitter.
    let children: Vec<(u8, Child)> = ROBOTS
        .iter()
        .map(|&r| (r, spawn_robot(dir.path(), r, &schedule_path)))
        .collect();
    // Per period, what each robot logged: (address, obeyed).
    let mut heard: BTreeMap<i64, Vec<(String, bool)>> = BTreeMap::new();
    for (robot, child) in children {
        let output = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "robot {robot}: {stderr}");
        let results = std::fs::read_to_string(dir.path().join(format!("robot{robot}.jsonl"))).unwrap();
        let lines: Vec<serde_json::Value> = results.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        assert_eq!(lines.len(), CYCLES, "robot {robot}");
        let mut obeyed = 0;
        for line in &lines {
            let k = period_of(line, period_s);
            assert!(
                (first..first + SCHEDULED).contains(&k),
                "robot {robot}: period {k} not scheduled"
            );
            let (whom, what) = scheduled(k);
            let burst = &line["burst"];
            assert_eq!(line["status"], "fix", "robot {robot}: {line}");
            assert_eq!(burst["crc_ok"], true, "robot {robot}, period {k}: {line}");
            assert_eq!(
                burst["address"].to_string().trim_matches('"'),
                whom,
                "robot {robot}: {line}"
            );
            assert_eq!((&burst["command"], &burst["parameter"]), (&what.into(), &2.into()));
            // A burst is not taken for a single chirp in the same band.
            assert!(line.get("command").is_none(), "robot {robot}: {line}");
            let own = whom == "all" || whom == robot.to_string();
            assert_eq!(burst["obeyed"], own, "robot {robot}, burst for {whom}: {line}");
            // The fins ran it (a 2 s run ends before the next window): or nothing, when not obeyed.
            let fins = &line["fins"];
            assert_eq!(
                (&fins["tail"], &fins["left"], &fins["right"]),
                (
                    &own.into(),
                    &(own && what == "left").into(),
                    &(own && what == "right").into()
                ),
                "robot {robot}, burst for {whom}: {line}"
            );
            obeyed += usize::from(own);
            heard.entry(k).or_default().push((whom.to_string(), own));
            // Logged for whom it was, obeyed or not.
            let logged = if own { "obeyed" } else { "for another robot" };
            assert!(
                stderr.lines().any(
                    |l| l.contains(&format!("cycle {}: burst for {whom} (", line["cycle"])) && l.ends_with(&logged)
                ),
                "robot {robot}: no `cycle {}: burst for {whom} ... {logged}` in {stderr}",
                line["cycle"]
            );
        }
        // Two turns of 1, 2, 3, all: its own twice and the broadcast twice.
        assert_eq!(obeyed, CYCLES / 2, "robot {robot}");
    }
    // Where all three heard a period, exactly its addressee obeyed (all three for a broadcast).
    let shared: Vec<_> = heard
        .iter()
        .filter(|(_, robots)| robots.len() == ROBOTS.len())
        .collect();
    assert!(
        shared.len() >= CYCLES - 2,
        "the robots heard the same transmissions: {heard:?}"
    );
    for (k, robots) in shared {
        let obeying = robots.iter().filter(|(_, own)| *own).count();
        let expected = if scheduled(*k).0 == "all" { 3 } else { 1 };
        assert_eq!(obeying, expected, "period {k}: {robots:?}");
    }
}
