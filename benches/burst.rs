//! Speed of the command-burst demodulator on one 2.5 s, 48 kHz recording holding a burst.
//! `cargo bench --bench burst`; figures are recorded in docs/PERFORMANCE.md.

use std::sync::Arc;

use criterion::{black_box, criterion_group, criterion_main, Criterion};

use fishloc::config::Config;
use fishloc::core::burst::demodulator::BurstReceiver;
use fishloc::core::burst::frame::{Address, BurstCommand, Frame};
use fishloc::core::burst::modulation::waveform;
use fishloc::core::burst::BurstLayout;
use fishloc::core::geometry::distance;
use fishloc::core::signal::chirp::Chirp;
use fishloc::sim::tank::{Emission, Scenario, TankSimulator};

const RECEIVER_M: [f64; 3] = [0.77, -0.77, 1.87];

fn demodulate(c: &mut Criterion) {
    let config = Config::default();
    let setup = config.setup();
    let layout = BurstLayout::new(&setup);
    let frame = Frame {
        address: Address::Robot(3),
        command: BurstCommand::Left,
        parameter: 0,
        period: 1,
    };
    let burst = Chirp::from_samples(
        &waveform(&layout, frame.encode()),
        layout.fs,
        layout.start_hz,
        layout.end_hz,
    )
    .expect("a burst is not silent");
    let scenario = Scenario {
        snr_db: 3.0,
        seed: 7,
        clock_offset_s: 0.013,
        extra: vec![Emission {
            chirp: Arc::new(burst),
            speaker: setup.commands.speaker,
            at_s: layout.at_s,
            amplitude: 1.0,
        }],
        ..Scenario::at(RECEIVER_M)
    };
    let mut samples = Vec::new();
    TankSimulator::new(&setup)
        .render(&scenario, &mut samples)
        .expect("scenario inside the tank");
    let flight_s = distance(RECEIVER_M, setup.speakers[setup.commands.speaker].position_m) / setup.sound_speed_m_s;
    let start_s = setup.capture.pre_roll_s + 0.013;
    let mut receiver = BurstReceiver::new(&setup);
    assert_eq!(
        receiver
            .heard(&samples, start_s, flight_s, 0.0)
            .and_then(|h| h.frame.ok()),
        Some(frame)
    );
    c.bench_function("burst_demodulate", |b| {
        b.iter(|| receiver.demodulate(black_box(&samples), start_s, flight_s, 0.0))
    });
}

criterion_group!(benches, demodulate);
criterion_main!(benches);
