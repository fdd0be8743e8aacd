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

/// Width and height of a PNG file, from its signature and IHDR chunk (panics if it is not one).
pub fn png_size(path: &std::path::Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bytes.len() > 33, "{}: too short for a PNG", path.display());
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}: PNG signature", path.display());
    assert_eq!(&bytes[12..16], b"IHDR", "{}: first chunk", path.display());
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    assert_eq!(
        &bytes[bytes.len() - 8..bytes.len() - 4],
        b"IEND",
        "{}: PNG end",
        path.display()
    );
    (be(&bytes[16..20]), be(&bytes[20..24]))
}
