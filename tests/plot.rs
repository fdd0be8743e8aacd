//! `fishloc plot`: a simulated recording drawn as a PNG of the documented size.

mod common;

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
    assert_eq!(common::png_size(&png), fishloc::plot::recording_png_size());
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
