//! `fishloc status` through the binary: on the results log a simulated run wrote, its JSON agrees
//! with the log's own lines (state, cycles, fixes, the last fix, the clock, the commands obeyed);
//! a missing or broken log is a clear error naming the problem.

mod common;

use serde_json::Value;

fn status(results: &std::path::Path, json: bool) -> std::process::Output {
    let mut command = common::fishloc();
    command.args(["status", "--results", &results.display().to_string()]);
    if json {
        command.arg("--json");
    }
    command.output().unwrap()
}

#[test]
fn status_summarises_the_log_a_run_wrote() {
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("results.jsonl");
    let run = common::fishloc()
        .args([
            "run",
            "--sim",
            "--cycles",
            "3",
            "--results",
            &results.display().to_string(),
        ])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let lines: Vec<Value> = std::fs::read_to_string(&results)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();

    let out = status(&results, true);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    let last = lines.last().unwrap();
    assert_eq!(summary["state"], last["state"]);
    assert_eq!(summary["last_cycle"], last["cycle"]);
    assert_eq!(summary["cycles"], lines.len());
    let fixes: Vec<&Value> = lines.iter().filter(|l| l["status"] == "fix").collect();
    assert!(!fixes.is_empty(), "the simulated tank gives fixes");
    assert_eq!(summary["fixes"], fixes.len());
    let last_fix = fixes.last().unwrap();
    assert_eq!(summary["last_fix"]["cycle"], last_fix["cycle"]);
    assert_eq!(summary["last_fix"]["position_m"], last_fix["position_m"]);
    assert_eq!(summary["clock_drift_ppm"], last["clock"]["drift_ppm"]);
    let obeyed = lines.iter().filter(|l| l["command"]["name"].is_string()).count();
    let counted: u64 = summary["commands"]
        .as_object()
        .unwrap()
        .values()
        .map(|n| n.as_u64().unwrap())
        .sum();
    assert_eq!(counted as usize, obeyed);
    // The run's transmissions are now in the past.
    assert!(summary["last_cycle_age_s"].as_f64().unwrap() > -60.0);

    let sentence = String::from_utf8(status(&results, false).stdout).unwrap();
    let state = last["state"].as_str().unwrap();
    assert!(sentence.starts_with(state), "{sentence}");
    assert!(
        sentence.contains(&format!("{} of {} cycles fixed", fixes.len(), lines.len())),
        "{sentence}"
    );
}

#[test]
fn a_missing_or_broken_log_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let absent = dir.path().join("absent.jsonl");
    let out = status(&absent, false);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("absent.jsonl: cannot read the results log"), "{stderr}");

    let broken = dir.path().join("broken.jsonl");
    std::fs::write(
        &broken,
        "{\"cycle\":0,\"time_utc\":\"2026-12-18T00:00:00Z\"}\nGARBAGE\n{\"cycle\":2}\n",
    )
    .unwrap();
    let out = status(&broken, false);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("broken.jsonl: line 2 is not a results line"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");

    let empty = dir.path().join("empty.jsonl");
    std::fs::write(&empty, "").unwrap();
    let stderr = String::from_utf8_lossy(&status(&empty, false).stderr).to_string();
    assert!(stderr.contains("the results log has no cycle yet"), "{stderr}");
}
