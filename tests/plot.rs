//! `fishloc plot`: a simulated recording drawn as a PNG of the documented size.

mod common;

use fishloc::config::Config;
use fishloc::io::wav::{self, OutputFormat};

#[test]
fn plot_command_draws_a_png() {
    let tmp = tempfile::tempdir().unwrap();
    let (rec, png) = (tmp.path().join("rec.wav"), tmp.path().join("rec.png"));
    let out = common::fishloc()
        .args([
            "simulate",
            "--position",
            "0.77,-0.77,1.87",
            "--snr-db",
            "25",
            "--seed",
            "3",
            "-o",
        ])
        .arg(&rec)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = common::fishloc()
        .arg("plot")
        .arg(&rec)
        .arg("-o")
        .arg(&png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(common::png_size(&png), fishloc::tools::plot::recording_png_size());
}

#[test]
fn plot_of_a_recording_with_a_command_chirp_draws_a_png() {
    let tmp = tempfile::tempdir().unwrap();
    let config = Config::default();
    let tx_path = tmp.path().join("tx.wav");
    let out = common::fishloc()
        .args(["transmit", "--command", "right", "--write"])
        .arg(&tx_path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let tx = wav::read(&tx_path).unwrap();
    let recording = common::hear_transmission(&config, &tx, [-1.2, 1.5, 0.6], 0.4871, 9);
    let (rec, png) = (tmp.path().join("rec.wav"), tmp.path().join("rec.png"));
    wav::write_mono(&rec, &recording, config.sample_rate_hz, OutputFormat::S32Stereo).unwrap();
    let out = common::fishloc()
        .arg("plot")
        .arg(&rec)
        .arg("-o")
        .arg(&png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(common::png_size(&png), fishloc::tools::plot::recording_png_size());
}

#[test]
fn plot_of_a_missing_file_names_it() {
    let tmp = tempfile::tempdir().unwrap();
    let out = common::fishloc()
        .args(["plot", "/nonexistent/rec.wav", "-o"])
        .arg(tmp.path().join("x.png"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/rec.wav"));
}
