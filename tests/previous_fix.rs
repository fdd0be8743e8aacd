//! `fishloc locate --previous-fix`: a recording beside S4 whose four pseudoranges have two roots
//! in the water, 0.96 m apart, is refused as `ambiguous` alone and fixed with a previous fix that
//! reaches one of them; a reach over both settles nothing.

mod common;

use serde_json::Value;

/// Simulated at 30 dB, seed 54: `fishloc locate` names the roots (3.737, -0.027, 2.514) and
/// (3.094, -0.044, 1.799) m.
const TRUTH: [f64; 3] = [3.1, -0.1, 1.85];

fn locate(args: &[&str]) -> Value {
    let out = common::fishloc().arg("locate").args(args).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn position(record: &Value) -> [f64; 3] {
    let p = record["position_m"]
        .as_array()
        .unwrap_or_else(|| panic!("no fix: {record}"));
    [0, 1, 2].map(|k| p[k].as_f64().unwrap())
}

#[test]
fn a_previous_fix_reaching_one_root_turns_an_ambiguous_rejection_into_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("beside_s4.wav");
    let wav_arg = wav.to_str().unwrap();
    let out = common::fishloc()
        .args(["simulate", "--position=3.1,-0.1,1.85", "--seed", "54", "-o", wav_arg])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let alone = locate(&[wav_arg]);
    assert_eq!(alone["reason_code"], "ambiguous", "{alone}");
    assert!(alone["reason"].as_str().unwrap().contains("two solutions"), "{alone}");

    // Trusted to within 0.3 m of where it was: the root there is the fix, its 95 % radii
    // covering the truth.
    let fixed = locate(&["--previous-fix", "3.05,-0.05,1.9,0.3", wav_arg]);
    assert_eq!(fixed["status"], "fix", "{fixed}");
    let p = position(&fixed);
    let error = &fixed["error_m"];
    let horizontal = (p[0] - TRUTH[0]).hypot(p[1] - TRUTH[1]);
    assert!(horizontal <= error["horizontal_95"].as_f64().unwrap(), "{fixed}");
    assert!(
        (p[2] - TRUTH[2]).abs() <= error["vertical_95"].as_f64().unwrap(),
        "{fixed}"
    );

    // The hint only chooses between roots, it never pulls a fix towards itself: near the other
    // root the fix is that root, or, when the refits from that root's reflections find arrivals
    // that fit only one root (they do since refits are on probation), the root by the truth,
    // its reported error covering the truth.
    let twin_record = locate(&["--previous-fix", "3.7,0,2.5,0.3", wav_arg]);
    let twin = position(&twin_record);
    let error = &twin_record["error_m"];
    let at_other_root = (twin[2] - 2.51).abs() < 0.05;
    let covers_truth = (twin[0] - TRUTH[0]).hypot(twin[1] - TRUTH[1]) <= error["horizontal_95"].as_f64().unwrap()
        && (twin[2] - TRUTH[2]).abs() <= error["vertical_95"].as_f64().unwrap();
    assert!(at_other_root || covers_truth, "{twin_record}");

    // A reach over both roots, or neither, settles nothing.
    for hint in ["3.4,-0.05,2.15,1.0", "0,0,1,0.5"] {
        let record = locate(&["--previous-fix", hint, wav_arg]);
        assert_eq!(record["reason_code"], "ambiguous", "{hint}: {record}");
    }
}
