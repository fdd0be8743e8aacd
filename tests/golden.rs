//! Regression suite: every recorded capture in `tests/golden/` must still give its expected
//! FIX record (`<name>.json` beside `<name>.wav`). Numbers may move by rounding-level amounts
//! (another CPU, another libm); anything else is a change of output: rebuild the expectations
//! with `tests/golden/update.sh` and say why in the commit.

mod common;

use serde_json::Value;

/// Allowed difference for a number at `key`: 0.01-sample arrivals, and the positions and
/// clock bias those allow. The refinement's optimum is flat along a shift of a whole cluster of
/// paths, so rounding-level differences (x86_64 against the ARM1176's FFT and libm) move an
/// arrival by a few thousandths of a sample, a range by a tenth of a millimetre, and a position
/// (VDOP about 4) by up to a millimetre.
fn tolerance(key: &str) -> f64 {
    match key {
        "arrival_sample" => 0.01,
        "snr_db" => 0.05,
        "clock_bias_s" => 1e-6,
        "position_m" => 2e-3,
        "statistic" | "threshold" | "gdop" | "pdop" | "hdop" | "vdop" => 2e-3,
        _ => 5e-4,
    }
}

fn compare(path: &str, key: &str, got: &Value, want: &Value, problems: &mut Vec<String>) {
    match (got, want) {
        (Value::Number(g), Value::Number(w)) => {
            let (g, w) = (g.as_f64().unwrap(), w.as_f64().unwrap());
            if (g - w).abs() > tolerance(key) {
                problems.push(format!("{path}: {g} (expected {w})"));
            }
        }
        (Value::Object(g), Value::Object(w)) => {
            for k in g.keys().chain(w.keys()) {
                match (g.get(k), w.get(k)) {
                    (Some(a), Some(b)) => compare(&format!("{path}.{k}"), k, a, b, problems),
                    (a, b) => problems.push(format!("{path}.{k}: {a:?} (expected {b:?})")),
                }
            }
        }
        (Value::Array(g), Value::Array(w)) if g.len() == w.len() => {
            for (i, (a, b)) in g.iter().zip(w).enumerate() {
                compare(&format!("{path}[{i}]"), key, a, b, problems);
            }
        }
        _ if got == want => {}
        _ => problems.push(format!("{path}: {got} (expected {want})")),
    }
}

#[test]
fn recorded_captures_give_their_expected_records() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut wavs: Vec<_> = std::fs::read_dir(dir.join("tests/golden"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "wav"))
        .collect();
    wavs.sort();
    assert!(wavs.len() >= 4, "golden captures missing: {wavs:?}");
    let mut problems = Vec::new();
    for wav in &wavs {
        let relative = wav.strip_prefix(dir).unwrap();
        let out = common::fishloc()
            .current_dir(dir)
            .arg("locate")
            .arg(relative)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}: {}",
            relative.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        let got: Value = serde_json::from_slice(&out.stdout).unwrap();
        let expected_path = wav.with_extension("json");
        let want: Value = serde_json::from_str(&std::fs::read_to_string(&expected_path).unwrap()).unwrap();
        compare(&relative.display().to_string(), "", &got, &want, &mut problems);
    }
    assert!(
        problems.is_empty(),
        "outputs changed (rebuild with tests/golden/update.sh if intended):\n{}",
        problems.join("\n")
    );
}
