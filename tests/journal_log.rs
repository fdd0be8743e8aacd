//! Log lines carry journald priorities under systemd: with stderr the stream `JOURNAL_STREAM`
//! names (`device:inode`, as systemd sets it), every line starts with its sd-daemon(3) prefix
//! (`<4>` warning, `<6>` info, `<3>` the closing error); with the variable naming another stream
//! (a child whose stderr was redirected) the lines stay plain.

mod common;

use std::os::unix::fs::MetadataExt;
use std::path::Path;

/// Runs `fishloc args` with stderr into `log`; `JOURNAL_STREAM` names `journal`'s device and
/// inode. Returns the exit code and stderr's lines.
fn run(args: &[&str], log: &Path, journal: &Path) -> (Option<i32>, Vec<String>) {
    let stream = std::fs::metadata(journal).unwrap();
    let status = common::fishloc()
        .args(args)
        .env("RUST_LOG", "info")
        .env("JOURNAL_STREAM", format!("{}:{}", stream.dev(), stream.ino()))
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(log).unwrap())
        .status()
        .unwrap();
    let text = std::fs::read_to_string(log).unwrap();
    (status.code(), text.lines().map(str::to_string).collect())
}

/// A results log whose last line was torn: opening it logs a warning, running logs info lines.
fn torn_results(dir: &Path) -> String {
    let results = dir.join("results.jsonl");
    std::fs::write(&results, "{\"cycle\":0}\n{\"cyc").unwrap();
    results.display().to_string()
}

fn line_with<'a>(lines: &'a [String], text: &str) -> &'a str {
    lines
        .iter()
        .find(|l| l.contains(text))
        .unwrap_or_else(|| panic!("no line with `{text}` in {lines:#?}"))
}

#[test]
fn under_the_journal_every_line_carries_its_priority() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("stderr");
    std::fs::write(&log, "").unwrap();
    let results = torn_results(dir.path());
    let (code, lines) = run(&["run", "--sim", "--cycles", "1", "--results", &results], &log, &log);
    assert_eq!(code, Some(0), "{lines:#?}");
    assert!(
        line_with(&lines, "torn last line").starts_with("<4>WARN "),
        "{lines:#?}"
    );
    assert!(line_with(&lines, "running:").starts_with("<6>INFO "), "{lines:#?}");
    assert!(lines.iter().all(|l| l.starts_with('<')), "{lines:#?}");

    // The closing error goes out as an error.
    let (code, lines) = run(&["locate", "absent.wav"], &log, &log);
    assert_eq!(code, Some(1));
    assert!(
        line_with(&lines, "could not be read").starts_with("<3>fishloc: "),
        "{lines:#?}"
    );
}

#[test]
fn with_stderr_elsewhere_the_lines_stay_plain() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("stderr");
    let elsewhere = dir.path().join("journal");
    std::fs::write(&elsewhere, "").unwrap();
    let results = torn_results(dir.path());
    let (code, lines) = run(
        &["run", "--sim", "--cycles", "1", "--results", &results],
        &log,
        &elsewhere,
    );
    assert_eq!(code, Some(0), "{lines:#?}");
    let warning = line_with(&lines, "torn last line");
    assert!(warning.starts_with('[') && warning.contains("WARN"), "{lines:#?}");
    assert!(!lines.iter().any(|l| l.starts_with('<')), "{lines:#?}");
}
