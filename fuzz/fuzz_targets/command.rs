//! Fuzz target: arbitrary audio, transmission start, sample-clock error and `[commands]` knobs
//! → `CommandBank::classify`, the daemon's command classifier. The audio is raw f32 (NaN,
//! infinities, huge values included), or a simulated recording with or without a command chirp
//! with fuzzer bytes spliced into the search segment, samples overwritten there, or the whole
//! recording scaled. It must return; every filter's SNR is finite or `-inf` (none heard); a
//! detected command passed the threshold and the margin with finite figures and is the best
//! filter's. The unmodified simulated chirp, scaled within reason, must be classified as played.
#![no_main]

use std::cell::RefCell;
use std::sync::Arc;

use arbitrary::Arbitrary;
use fishloc::core::command::{self, CommandBank, CommandDecision, COMMANDS, SEARCH_BEFORE_S};
use fishloc::config::{Config, DEFAULT_TOML};
use fishloc::sim::tank::{Emission, Scenario, TankSimulator};
use libfuzzer_sys::fuzz_target;

#[derive(Debug, Arbitrary)]
enum Audio {
    /// Little-endian f32 samples, as many as the bytes hold, as the whole recording.
    Raw(Vec<u8>),
    /// Simulated recording `recording % 4` (no command, forward, left, right) with little-endian
    /// f32 samples written from `offset` samples into the default search segment on (wrapping
    /// inside the rest of the recording).
    Spliced { recording: u8, offset: u16, bytes: Vec<u8> },
    /// The same with (index, value) overwrites from the default search segment on, wrapping.
    Edited { recording: u8, edits: Vec<(u16, f32)> },
    /// The same scaled by one factor (underflow, overflow to inf).
    Scaled { recording: u8, factor: f32 },
}

/// When the transmission starts in the recording (s after its first sample).
#[derive(Debug, Arbitrary)]
enum Start {
    /// Where the simulator put it, moved by this many samples.
    Nominal(i16),
    Any(f64),
}

#[derive(Debug, Arbitrary)]
enum Clock {
    Ppm(i16),
    Any(f64),
}

/// The `[commands]` section in units that reach the validated range often; the config's own
/// validation decides what is accepted.
#[derive(Debug, Arbitrary, Clone, Copy, PartialEq)]
struct Knobs {
    at_ms: u16,
    threshold_cdb: i16,
    margin_cdb: u16,
    /// Per command: exponential sweep?, start and end (Hz), duration (10 µs steps).
    chirps: [(bool, u16, u16, u16); 3],
}

impl Knobs {
    fn toml(&self) -> String {
        // Edits only after `[commands]`: `[detection]` has a `threshold_db` too.
        let at = DEFAULT_TOML
            .find("[commands]\n")
            .expect("the default has a [commands] section");
        let commands = DEFAULT_TOML[at..]
            .replacen("at_s = 1.2", &format!("at_s = {:?}", f64::from(self.at_ms) * 1e-3), 1)
            .replacen(
                "threshold_db = 14.0",
                &format!("threshold_db = {:?}", f64::from(self.threshold_cdb) * 0.01),
                1,
            )
            .replacen(
                "margin_db = 6.0",
                &format!("margin_db = {:?}", f64::from(self.margin_cdb) * 0.01),
                1,
            );
        let mut text = format!("{}{commands}", &DEFAULT_TOML[..at]);
        for (name, (exponential, start, end, duration)) in ["forward", "left", "right"].iter().zip(self.chirps) {
            let section = format!("[commands.{name}]\n");
            let at = text.find(&section).expect("the default has every command section");
            let body_start = at + section.len();
            let body_end = body_start + text[body_start..].find("\n\n").expect("sections end in a blank line");
            let sweep = if exponential { "exponential" } else { "linear" };
            let body = format!(
                "sweep = \"{sweep}\"\nstart_hz = {:?}\nend_hz = {:?}\nduration_s = {:?}",
                f64::from(start),
                f64::from(end),
                f64::from(duration) * 1e-5
            );
            text.replace_range(body_start..body_end, &body);
        }
        text
    }
}

#[derive(Debug, Arbitrary)]
struct Input {
    audio: Audio,
    start: Start,
    clock: Clock,
    /// `None`: the default config.
    knobs: Option<Knobs>,
}

struct State {
    default: (Config, CommandBank),
    /// The last custom config and its bank: planning the filters costs more than classifying.
    custom: Option<(Knobs, Config, CommandBank)>,
    /// Simulated recordings (default config) without a command, then with each in `COMMANDS`.
    recordings: [Vec<f32>; 4],
    samples: Vec<f32>,
}

/// Where the simulator puts the transmission: the receiver's clock is exact.
fn nominal_start_s(config: &Config) -> f64 {
    config.capture.pre_roll_s
}

fn render(config: &Config, command: Option<usize>) -> Vec<f32> {
    let chirps = command::command_chirps(&config.setup());
    let scenario = Scenario {
        extra: command
            .map(|k| Emission {
                chirp: Arc::clone(&chirps[k]),
                speaker: config.commands.speaker,
                at_s: config.commands.at_s,
                amplitude: 1.0,
            })
            .into_iter()
            .collect(),
        ..Scenario::at([0.77, -0.77, 1.87])
    };
    let mut out = Vec::new();
    TankSimulator::new(&config.setup())
        .render(&scenario, &mut out)
        .expect("the scenario renders");
    out
}

thread_local! {
    static STATE: RefCell<State> = RefCell::new({
        let config = Config::default();
        State {
            recordings: [None, Some(0), Some(1), Some(2)].map(|c| render(&config, c)),
            default: (config.clone(), CommandBank::new(&config.setup())),
            custom: None,
            samples: Vec::new(),
        }
    });
}

fn f32s(bytes: &[u8]) -> impl Iterator<Item = f32> + '_ {
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

fn check(decision: &CommandDecision, config: &Config) {
    for snr in decision.snr_db {
        assert!(snr.is_finite() || snr == f64::NEG_INFINITY, "{decision:?}");
    }
    if let Some(d) = decision.detected {
        let k = COMMANDS
            .iter()
            .position(|&c| c == d.command)
            .expect("a configured command");
        assert_eq!(d.snr_db, decision.snr_db[k], "{decision:?}");
        assert!(d.snr_db.is_finite() && d.margin_db.is_finite(), "{decision:?}");
        assert!(d.snr_db >= config.commands.threshold_db, "{decision:?}");
        assert!(d.margin_db >= config.commands.margin_db, "{decision:?}");
        assert!(decision.snr_db.iter().all(|&s| s <= d.snr_db), "{decision:?}");
    }
}

fuzz_target!(|input: Input| {
    STATE.with_borrow_mut(|s| {
        let (config, bank) = match input.knobs {
            None => (&s.default.0, &mut s.default.1),
            Some(knobs) => {
                if s.custom.as_ref().is_none_or(|(k, _, _)| *k != knobs) {
                    let Ok(config) = Config::from_toml_str(&knobs.toml(), "fuzz.toml") else {
                        return;
                    };
                    let bank = CommandBank::new(&config.setup());
                    s.custom = Some((knobs, config, bank));
                }
                let (_, config, bank) = s.custom.as_mut().expect("just built");
                (&*config, bank)
            }
        };
        let defaults = &s.default.0;
        let segment_first =
            ((nominal_start_s(defaults) + defaults.commands.at_s - SEARCH_BEFORE_S) * defaults.fs()) as usize;
        s.samples.clear();
        let mut played = None;
        match &input.audio {
            Audio::Raw(bytes) => s.samples.extend(f32s(bytes)),
            Audio::Spliced {
                recording,
                offset,
                bytes,
            } => {
                let recording = &s.recordings[usize::from(*recording % 4)];
                s.samples.extend_from_slice(recording);
                // The offset wraps inside the recording's tail from the segment on.
                let from = segment_first + usize::from(*offset) % (recording.len() - segment_first);
                for (slot, v) in s.samples[from..].iter_mut().zip(f32s(bytes)) {
                    *slot = v;
                }
            }
            Audio::Edited { recording, edits } => {
                s.samples.extend_from_slice(&s.recordings[usize::from(*recording % 4)]);
                let n = s.samples.len();
                for &(index, value) in edits {
                    s.samples[(segment_first + usize::from(index)) % n] = value;
                }
            }
            Audio::Scaled { recording, factor } => {
                let k = usize::from(*recording % 4);
                s.samples.extend(s.recordings[k].iter().map(|v| v * factor));
                if (1e-3..=1e3).contains(&factor.abs()) {
                    played = Some(k.checked_sub(1).map(|c| COMMANDS[c]));
                }
            }
        }
        let start_s = match input.start {
            Start::Nominal(offset) => nominal_start_s(defaults) + f64::from(offset) / defaults.fs(),
            Start::Any(s) => s,
        };
        let ppm = match input.clock {
            Clock::Ppm(ppm) => f64::from(ppm),
            Clock::Any(ppm) => ppm,
        };
        let decision = bank.classify(&s.samples, start_s, ppm);
        check(&decision, config);
        // The simulated chirp, scaled, in its place: 20 ms of start error and 1000 ppm stay
        // well inside the search segment.
        let near = matches!(input.start, Start::Nominal(o) if o.unsigned_abs() <= 960)
            && matches!(input.clock, Clock::Ppm(p) if p.unsigned_abs() <= 1000);
        if let (Some(played), true, None) = (played, near, input.knobs) {
            assert_eq!(decision.detected.map(|d| d.command), played, "{decision:?}");
        }
    });
});
