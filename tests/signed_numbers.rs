//! Every option that takes a signed number accepts `-20` as well as `=-20`, through the binary.
//! Each row passes its option a negative value as a separate argument and checks what the run
//! did with it: a value that parsed either works or is refused by the command's own check,
//! never by clap's "unexpected argument". The binary's unit test fails when an option taking a
//! signed number has no row here.

mod common;

use std::path::Path;

/// What a run given a negative value must show.
enum Expect {
    /// Success, with this on stdout.
    Prints(&'static str),
    /// The command's own refusal of the value, with this on stderr.
    Refuses(&'static str),
}

/// (subcommand, option, negative value, the other arguments, expectation); `REC` is replaced by
/// a simulated recording, `OUT` by a file to write.
const ROWS: &[(&str, &str, &str, &[&str], Expect)] = &[
    (
        "calibrate",
        "--drift-ppm",
        "-20",
        // An empty positions file: the value parsed, the recording has no position.
        &["--positions", "/dev/null", "-o", "OUT", "REC"],
        Expect::Refuses("has no line in /dev/null"),
    ),
    (
        "locate",
        "--drift-ppm",
        "-20",
        &["REC"],
        Expect::Prints("\"sample_clock_ppm\":-"),
    ),
    (
        "locate",
        "--depth-m",
        "-0.5",
        &["REC"],
        Expect::Refuses("--depth-m -0.5: the depth below the surface must be a finite number >= 0"),
    ),
    (
        "locate",
        "--depth-sigma-m",
        "-0.02",
        &["--depth-m", "1", "REC"],
        Expect::Refuses("--depth-sigma-m -0.02: the depth's 1-sigma must be a positive"),
    ),
    (
        "locate",
        "--water-temp-c",
        "-1",
        &["REC"],
        Expect::Refuses("--water-temp-c -1: outside the sound speed equation's 0 to 40 °C"),
    ),
    (
        "locate",
        "--previous-fix",
        "-0.5,0.3,1.2,0.5",
        &["REC"],
        Expect::Prints("\"class\":\"FIX\""),
    ),
    (
        "locate",
        "--expect-start-s",
        "-0.1",
        &["REC"],
        Expect::Prints("\"class\":\"FIX\""),
    ),
    ("simulate", "--position", "-1,0.5,1", &["-o", "OUT"], Expect::Prints("")),
    (
        "simulate",
        "--snr-db",
        "-3",
        &["--position", "1,0,1", "-o", "OUT"],
        Expect::Prints(""),
    ),
    (
        "simulate",
        "--clock-offset-s",
        "-0.01",
        &["--position", "1,0,1", "-o", "OUT"],
        Expect::Prints(""),
    ),
    (
        "simulate",
        "--drift-ppm",
        "-20",
        &["--position", "1,0,1", "-o", "OUT"],
        Expect::Prints(""),
    ),
    (
        "demo",
        "--position",
        "-0.5,0.5,1",
        &[],
        Expect::Prints("receiver at (-0.500, 0.500, 1.000) m"),
    ),
    ("demo", "--snr-db", "-3", &[], Expect::Prints("SNR -3 dB")),
    (
        "run",
        "--speed",
        "-1",
        &["--sim", "--cycles", "1"],
        Expect::Refuses("simulation speed -1 must be"),
    ),
    (
        "run",
        "--sim-drift-ppm",
        "-20",
        &["--sim", "--cycles", "1", "--results", "OUT"],
        Expect::Prints("-20.0 ppm"),
    ),
    (
        "run",
        "--sim-clock-offset-s",
        "-0.01",
        &["--sim", "--cycles", "1", "--results", "OUT"],
        Expect::Prints("-10.0 ms"),
    ),
    (
        "check",
        "--seconds",
        "-1",
        &["--record"],
        Expect::Refuses("--seconds -1: must be positive"),
    ),
    ("eval", "--snr-db", "-3", &["--seeds", "1"], Expect::Prints("\n  -3.0 ")),
    (
        "eval",
        "--shadowed",
        "-0.1",
        &["--seeds", "1"],
        Expect::Refuses("-0.1 is not within 0-1"),
    ),
    (
        "eval",
        "--depth-aided",
        "-0.02",
        &[],
        Expect::Refuses("--depth-aided -0.02: the depth's 1-sigma must be a positive"),
    ),
    (
        "eval",
        "--depth-bias-m",
        "-0.5",
        // The bias passes its check; the zero sigma is then refused, so nothing is evaluated.
        &["--depth-aided", "0"],
        Expect::Refuses("--depth-aided 0: the depth's 1-sigma must be a positive"),
    ),
    (
        "eval",
        "--tank-wider-m",
        "-0.1",
        &["--seeds", "1", "--snr-db", "40"],
        Expect::Prints("snr_db"),
    ),
    (
        "eval",
        "--tank-deeper-m",
        "-0.1",
        &["--seeds", "1", "--snr-db", "40"],
        Expect::Prints("snr_db"),
    ),
    (
        "eval",
        "--sample-clock-ppm",
        "-20",
        &["--seeds", "1", "--snr-db", "40"],
        Expect::Prints("snr_db"),
    ),
    (
        "gdop",
        "--resolution",
        "-1",
        &[],
        Expect::Refuses("resolution -1 m must be a positive"),
    ),
    (
        "gdop",
        "--start",
        "-1,0,1",
        &["--resolution", "1"],
        Expect::Prints("GDOP"),
    ),
];

fn run(args: &[String]) -> std::process::Output {
    common::fishloc().args(args).output().expect("run fishloc")
}

fn simulated_recording(dir: &Path) -> String {
    let path = dir.join("rec.wav").display().to_string();
    let out = run(&["simulate", "--position", "0.5,0.5,1", "-o", &path].map(String::from));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    path
}

#[test]
fn every_signed_option_takes_a_negative_value_as_its_own_argument() {
    let dir = tempfile::tempdir().unwrap();
    let recording = simulated_recording(dir.path());
    for (i, (command, option, value, rest, expect)) in ROWS.iter().enumerate() {
        let output = dir.path().join(format!("out{i}")).display().to_string();
        let mut args = vec![command.to_string(), option.to_string(), value.to_string()];
        args.extend(rest.iter().map(|a| match *a {
            "REC" => recording.clone(),
            "OUT" => output.clone(),
            other => other.to_string(),
        }));
        let out = run(&args);
        let (stdout, stderr) = (
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
        );
        let shown = format!("fishloc {}\nstdout: {stdout}\nstderr: {stderr}", args.join(" "));
        assert!(!stderr.contains("unexpected argument"), "{shown}");
        match expect {
            Expect::Prints(text) => {
                assert!(out.status.success(), "{shown}");
                assert!(stdout.contains(text), "expected `{text}`: {shown}");
            }
            Expect::Refuses(text) => {
                assert!(!out.status.success(), "{shown}");
                assert!(stderr.contains(text), "expected `{text}`: {shown}");
            }
        }
    }
}

/// `=-20` still works, and gives the same record as `-20`.
#[test]
fn the_equals_form_gives_the_same_result() {
    let dir = tempfile::tempdir().unwrap();
    let recording = simulated_recording(dir.path());
    let spaced = run(&["locate", "--drift-ppm", "-20", &recording].map(String::from));
    let joined = run(&["locate", "--drift-ppm=-20", &recording].map(String::from));
    assert!(spaced.status.success() && joined.status.success());
    assert_eq!(spaced.stdout, joined.stdout);
}
