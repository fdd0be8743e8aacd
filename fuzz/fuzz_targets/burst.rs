//! Fuzz target: the command burst's inputs. (1) Arbitrary text as a transmitter command
//! schedule (`CommandSchedule::parse`, old and robot-naming lines, as `transmit --commands`,
//! `run --sim-schedule` and, after a time of 0, `simulate --command` read it) under each scheme:
//! it must return, and every period it lists gives extras the transmitter file accepts.
//! (2) Arbitrary audio, timing and `[commands.burst]` / `commands.scheme` knobs →
//! `BurstReceiver::demodulate` and `heard`: they must return; margins are finite and within
//! [0, 99] dB; a heard burst passed the threshold and its frame, when the CRC holds, re-encodes
//! to its word. The unmodified simulated burst, in its place, is decoded as sent.
#![no_main]

use std::cell::RefCell;
use std::sync::Arc;

use arbitrary::Arbitrary;
use fishloc::config::{Config, DEFAULT_TOML};
use fishloc::core::burst::demodulator::BurstReceiver;
use fishloc::core::burst::frame::{Address, BurstCommand, Frame};
use fishloc::core::burst::{modulation, BurstLayout};
use fishloc::core::geometry::distance;
use fishloc::core::signal::chirp::Chirp;
use fishloc::sim::tank::{Emission, Scenario, TankSimulator};
use fishloc::tools::transmit::{self, CommandSchedule};
use libfuzzer_sys::fuzz_target;

const RECEIVER: [f64; 3] = [0.77, -0.77, 1.87];

#[derive(Debug, Arbitrary, Clone, Copy, PartialEq)]
struct Knobs {
    /// 0 chirps, 1 bursts, 2 both (others: an unknown name).
    scheme: u8,
    robot_id: u8,
    at_ms: u16,
    start_hz: u16,
    end_hz: u16,
    threshold_cdb: i16,
}

impl Knobs {
    fn toml(&self) -> String {
        let scheme = ["chirps", "bursts", "both"].get(usize::from(self.scheme)).unwrap_or(&"morse");
        let at = DEFAULT_TOML.find("\n[commands.burst]\n").expect("the default has a burst section");
        let burst = DEFAULT_TOML[at..]
            .replacen("robot_id = 0", &format!("robot_id = {}", self.robot_id), 1)
            .replacen("at_s = 1.3", &format!("at_s = {:?}", f64::from(self.at_ms) * 1e-3), 1)
            .replacen(
                "start_hz = 9500.0\nend_hz = 13000.0",
                &format!("start_hz = {:?}\nend_hz = {:?}", f64::from(self.start_hz), f64::from(self.end_hz)),
                1,
            )
            .replacen(
                "threshold_db = 8.0",
                &format!("threshold_db = {:?}", f64::from(self.threshold_cdb) * 0.01),
                1,
            );
        format!("{}{burst}", &DEFAULT_TOML[..at]).replacen("scheme = \"both\"", &format!("scheme = \"{scheme}\""), 1)
    }
}

#[derive(Debug, Arbitrary)]
enum Audio {
    /// Little-endian f32 samples as the whole recording.
    Raw(Vec<u8>),
    /// The simulated recording with its burst, (index, value) overwrites from the burst on.
    Edited(Vec<(u16, f32)>),
    /// The same scaled by one factor.
    Scaled(f32),
}

#[derive(Debug, Arbitrary)]
enum Input {
    Schedule { text: String, scheme: u8 },
    Audio {
        audio: Audio,
        /// Samples moved from the simulator's start, or any start (s).
        start: Result<i16, f64>,
        flight_s: f64,
        ppm: f64,
        knobs: Option<Knobs>,
    },
}

struct State {
    default: (Config, BurstReceiver),
    custom: Option<(Knobs, Config, BurstReceiver)>,
    recording: Vec<f32>,
    sent: Frame,
    samples: Vec<f32>,
}

fn render(config: &Config, frame: &Frame) -> Vec<f32> {
    let layout = BurstLayout::new(&config.setup());
    let burst = modulation::waveform(&layout, frame.encode());
    let scenario = Scenario {
        extra: vec![Emission {
            chirp: Arc::new(Chirp::from_samples(&burst, layout.fs, layout.start_hz, layout.end_hz).expect("not silent")),
            speaker: config.commands.speaker,
            at_s: layout.at_s,
            amplitude: 1.0,
        }],
        ..Scenario::at(RECEIVER)
    };
    let mut out = Vec::new();
    TankSimulator::new(&config.setup()).render(&scenario, &mut out).expect("the scenario renders");
    out
}

thread_local! {
    static STATE: RefCell<State> = RefCell::new({
        let config = Config::default();
        let sent = Frame { address: Address::Robot(7), command: BurstCommand::Left, parameter: 3, period: 2 };
        State {
            recording: render(&config, &sent),
            sent,
            default: (config.clone(), BurstReceiver::new(&config.setup())),
            custom: None,
            samples: Vec::new(),
        }
    });
}

fn schedule(text: &str, scheme: u8) {
    let mut config = Config::default();
    config.commands.scheme = match scheme % 3 {
        0 => fishloc::config::CommandScheme::Chirps,
        1 => fishloc::config::CommandScheme::Bursts,
        _ => fishloc::config::CommandScheme::Both,
    };
    let Ok(parsed) = CommandSchedule::parse(text, "fuzz", &config) else {
        return;
    };
    // Each listed period's extras build a transmitter file (checked on the first few: building is slow).
    for period in text.lines().filter_map(|l| l.split_whitespace().next()?.parse::<i64>().ok()).take(3) {
        if let Some(scheduled) = parsed.command_for(period) {
            transmit::build(&config, &transmit::extras_for(&config, scheduled, period)).expect("extras fit the file");
        }
    }
}

fuzz_target!(|input: Input| {
    let (audio, start, flight_s, ppm, knobs) = match input {
        Input::Schedule { text, scheme } => return schedule(&text, scheme),
        Input::Audio { audio, start, flight_s, ppm, knobs } => (audio, start, flight_s, ppm, knobs),
    };
    STATE.with_borrow_mut(|s| {
        let (config, receiver) = match knobs {
            None => (&s.default.0, &mut s.default.1),
            Some(knobs) => {
                if s.custom.as_ref().is_none_or(|(k, _, _)| *k != knobs) {
                    let Ok(config) = Config::from_toml_str(&knobs.toml(), "fuzz.toml") else {
                        return;
                    };
                    let receiver = BurstReceiver::new(&config.setup());
                    s.custom = Some((knobs, config, receiver));
                }
                let (_, config, receiver) = s.custom.as_mut().expect("just built");
                (&*config, receiver)
            }
        };
        let defaults = &s.default.0;
        let burst_first = ((defaults.capture.pre_roll_s + defaults.commands.burst.at_s) * defaults.fs()) as usize;
        s.samples.clear();
        let mut intact = false;
        match &audio {
            Audio::Raw(bytes) => s
                .samples
                .extend(bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
            Audio::Edited(edits) => {
                s.samples.extend_from_slice(&s.recording);
                let n = s.samples.len();
                for &(index, value) in edits {
                    s.samples[(burst_first + usize::from(index)) % n] = value;
                }
                intact = edits.is_empty();
            }
            Audio::Scaled(factor) => {
                s.samples.extend(s.recording.iter().map(|v| v * factor));
                intact = (1e-3..=1e3).contains(&factor.abs());
            }
        }
        let true_flight_s = distance(RECEIVER, defaults.speakers[defaults.commands.speaker].position_m) / defaults.sound_speed_m_s;
        let (start_s, flight_s, ppm) = match start {
            Ok(offset) => (defaults.capture.pre_roll_s + f64::from(offset) / defaults.fs(), true_flight_s, 0.0),
            Err(start_s) => (start_s, flight_s, ppm),
        };
        if let Some(d) = receiver.demodulate(&s.samples, start_s, flight_s, ppm) {
            assert!(d.margins_db.iter().all(|m| m.is_finite() && (0.0..=99.0).contains(m)), "{d:?}");
            assert!(d.snr_db.is_finite(), "{d:?}");
        }
        let heard = receiver.heard(&s.samples, start_s, flight_s, ppm);
        if let Some(h) = heard {
            assert!(h.snr_db >= config.commands.burst.threshold_db, "{h:?}");
            if let Ok(frame) = h.frame {
                assert_eq!(frame.encode(), h.word, "{h:?}");
            }
        }
        // The simulated burst, scaled within reason, within 2 samples of its start.
        if intact && knobs.is_none() && matches!(start, Ok(o) if o.unsigned_abs() <= 2) {
            assert_eq!(heard.and_then(|h| h.frame.ok()), Some(s.sent), "{heard:?}");
        }
    });
});
