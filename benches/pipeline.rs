//! Speed of the localization pipeline on one 2.5 s, 48 kHz recording, whole and by stage.
//! `cargo bench --bench pipeline`; figures are recorded in docs/PERFORMANCE.md.

use criterion::{black_box, criterion_group, criterion_main, Criterion};

use fishloc::arrivals::{ArrivalDetector, LocateHints};
use fishloc::config::Config;
use fishloc::pipeline::Locator;
use fishloc::pseudorange;
use fishloc::signal::chirp::Chirp;
use fishloc::signal::matched_filter::MatchedFilter;
use fishloc::sim::{Scenario, TankSimulator};
use fishloc::solution::{self, SolverSettings};

fn recording(config: &Config) -> Vec<f32> {
    let mut samples = Vec::new();
    let scenario = Scenario {
        snr_db: 20.0,
        seed: 7,
        clock_offset_s: 0.013,
        ..Scenario::at([0.77, -0.77, 1.87])
    };
    TankSimulator::new(config)
        .render(&scenario, &mut samples)
        .expect("scenario inside the tank");
    samples
}

fn stages(c: &mut Criterion) {
    let config = Config::default();
    let samples = recording(&config);
    let hints = LocateHints::from_config(&config);

    let mut locator = Locator::new(&config);
    c.bench_function("locate (whole pipeline, 2.5 s recording)", |b| {
        b.iter(|| black_box(locator.locate(black_box(&samples), &hints)))
    });

    let chirp = Chirp::localization(&config);
    let mut filter = MatchedFilter::new(&chirp, samples.len());
    c.bench_function("matched filter: coarse envelope", |b| {
        b.iter(|| filter.coarse(black_box(&samples)))
    });

    let mut detector = ArrivalDetector::new(&config, samples.len(), filter.decimation());
    c.bench_function("arrivals (coarse envelope + path resolution)", |b| {
        b.iter(|| black_box(detector.detect(&mut filter, black_box(&samples), &hints).is_ok()))
    });

    let arrivals = detector
        .detect(&mut filter, &samples, &hints)
        .expect("chirps found")
        .clone();
    let mut measurements = Vec::new();
    c.bench_function("pseudoranges", |b| {
        b.iter(|| pseudorange::measurements(&config, &hints, black_box(&arrivals), &mut measurements))
    });

    let settings = SolverSettings::from_config(&config);
    c.bench_function("solution (Bancroft + weighted least squares)", |b| {
        b.iter(|| black_box(solution::solve(&settings, black_box(&measurements)).is_ok()))
    });

    let sim = TankSimulator::new(&config);
    let mut out = Vec::new();
    let scenario = Scenario {
        snr_db: 20.0,
        ..Scenario::at([0.77, -0.77, 1.87])
    };
    c.bench_function("simulator: one 2.5 s window with multipath", |b| {
        b.iter(|| sim.render(black_box(&scenario), &mut out).is_ok())
    });
}

criterion_group!(benches, stages);
criterion_main!(benches);
