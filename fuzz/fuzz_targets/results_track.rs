//! Fuzz target: a results log → `io::results_log::parse` and `tools::track::track` (what
//! `fishloc smooth` and `fishloc plot LOG` read), on the default configuration. The first byte
//! picks the input: 0, the rest as text; otherwise two good results lines with the rest spliced
//! in at a position the second byte picks. Nothing may panic; an error names a line of the text;
//! an accepted log has one tracked cycle per cycle read.
#![no_main]

use std::sync::OnceLock;

use fishloc::config::Config;
use fishloc::core::setup::Setup;
use fishloc::io::results_log::{self, ResultsLogError};
use fishloc::tools::track;
use libfuzzer_sys::fuzz_target;

/// Two cycles of `fishloc run --sim`, cut to the fields the reader takes.
const GOOD: &str = concat!(
    r#"{"class":"FIX","schema":5,"status":"fix","position_m":[0.8876,0.2021,1.7647],"error_m":{"sigma":[0.0541,0.0478,0.1269],"horizontal_95":0.1328,"vertical_95":0.2487},"speakers":[{"name":"S1","heard":true,"pseudorange_m":789.2271,"used":true,"sigma_m":0.03},{"name":"S2","heard":true,"pseudorange_m":788.9791,"used":true,"sigma_m":0.03},{"name":"S3","heard":true,"pseudorange_m":788.106,"used":true,"sigma_m":0.03},{"name":"S4","heard":true,"pseudorange_m":787.5393,"used":true,"sigma_m":0.03}],"cycle":0,"state":"tracking","time_utc":"2026-12-18T04:46:40.000Z","clock":{"correction_s":0.0,"stepped_s":0.0}}"#,
    "\n",
    r#"{"class":"FIX","schema":5,"status":"fix","position_m":[0.8495,0.2446,1.7666],"error_m":{"sigma":[0.0545,0.0477,0.1276],"horizontal_95":0.1336,"vertical_95":0.25},"speakers":[{"name":"S1","heard":true,"pseudorange_m":744.9738,"used":true,"sigma_m":0.03},{"name":"S2","heard":true,"pseudorange_m":744.6737,"used":true,"sigma_m":0.03},{"name":"S3","heard":true,"pseudorange_m":743.8459,"used":true,"sigma_m":0.03},{"name":"S4","heard":true,"pseudorange_m":743.3309,"used":true,"sigma_m":0.03}],"cycle":1,"state":"tracking","time_utc":"2026-12-18T04:46:50.030Z","clock":{"correction_s":0.030398475767570377,"stepped_s":0.0}}"#,
    "\n"
);

fuzz_target!(|data: &[u8]| {
    static SETUP: OnceLock<Setup> = OnceLock::new();
    let setup = SETUP.get_or_init(|| Config::default().setup());
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let text = match (mode, rest.split_first()) {
        (0, _) => String::from_utf8_lossy(rest).into_owned(),
        (_, Some((&at, splice))) => {
            let at = usize::from(at) * GOOD.len() / 256;
            let mut bytes = GOOD.as_bytes()[..at].to_vec();
            bytes.extend_from_slice(splice);
            bytes.extend_from_slice(&GOOD.as_bytes()[at..]);
            String::from_utf8_lossy(&bytes).into_owned()
        }
        _ => return,
    };
    let lines = text.split_inclusive('\n').count();
    match results_log::parse(&text, setup, &mut |_, _| {}) {
        Ok(log) => {
            assert!(log.cycles.iter().all(|c| c.line >= 1 && c.line <= lines));
            if let Ok(tracked) = track::track(&log, setup) {
                assert_eq!(tracked.len(), log.cycles.len());
            }
        }
        Err(ResultsLogError::Empty) => assert!(text.trim().is_empty()),
        Err(e) => {
            let message = e.to_string();
            let line: usize = message
                .strip_prefix("line ")
                .and_then(|m| m.split(':').next())
                .and_then(|n| n.parse().ok())
                .unwrap_or_else(|| panic!("no line named: {message}"));
            assert!(line >= 1 && line <= lines, "{message}");
        }
    }
});
