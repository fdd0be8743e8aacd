//! Shared test helpers: where the authors' reference files are.
#![allow(dead_code)]

use std::path::PathBuf;

/// The reference transmitter files: `$FISHLOC_REFERENCE_DIR`, else `../shared/reference` beside
/// the checkout. Absent: `None` with a note (the caller skips), except under CI, where their
/// absence fails the test.
pub fn reference_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("FISHLOC_REFERENCE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/reference"));
    if dir.join("10ms_chirp_seq.wav").is_file() {
        return Some(dir);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!(
            "reference files not found in {} (set FISHLOC_REFERENCE_DIR); required under CI",
            dir.display()
        );
    }
    eprintln!(
        "SKIPPED: reference files not found in {} (set FISHLOC_REFERENCE_DIR)",
        dir.display()
    );
    None
}

pub fn fishloc() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_fishloc"))
}
