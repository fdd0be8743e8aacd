//! Speed of the localization pipeline on one 2.5 s, 48 kHz recording, whole and by stage, and
//! of the daemon's search window (a period plus a normal window).
//! `cargo bench --bench pipeline`; figures are recorded in docs/PERFORMANCE.md.

use criterion::{black_box, criterion_group, criterion_main, Criterion};

use fishloc::config::Config;
use fishloc::core::arrivals::{ArrivalDetector, LocateHints, SpeakerArrival};
use fishloc::core::geometry::distance;
use fishloc::core::pipeline::Locator;
use fishloc::core::propagation;
use fishloc::core::pseudorange;
use fishloc::core::refine::{PathRefiner, RefineSettings};
use fishloc::core::signal::chirp::Chirp;
use fishloc::core::signal::matched_filter::MatchedFilter;
use fishloc::core::solution::{self, Measurement, SolverSettings};
use fishloc::sim::tank::{Scenario, TankSimulator};

const RECEIVER_M: [f64; 3] = [0.77, -0.77, 1.87];

fn recording(config: &Config) -> Vec<f32> {
    let mut samples = Vec::new();
    let scenario = Scenario {
        snr_db: 20.0,
        seed: 7,
        clock_offset_s: 0.013,
        ..Scenario::at(RECEIVER_M)
    };
    TankSimulator::new(&config.setup())
        .render(&scenario, &mut samples)
        .expect("scenario inside the tank");
    samples
}

fn stages(c: &mut Criterion) {
    let config = Config::default();
    let samples = recording(&config);
    let hints = LocateHints::from_setup(&config.setup());

    let mut locator = Locator::new(&config.setup());
    c.bench_function("locate (whole pipeline, 2.5 s recording)", |b| {
        b.iter(|| black_box(locator.locate(black_box(&samples), &hints)))
    });

    // The daemon's search window, the transmission 6 s in (where a clock 6 s slow puts it).
    let search_setup = config.search_setup();
    let mut long = Vec::new();
    let scenario = Scenario {
        snr_db: 20.0,
        seed: 7,
        clock_offset_s: 6.013,
        ..Scenario::at(RECEIVER_M)
    };
    TankSimulator::new(&search_setup)
        .render(&scenario, &mut long)
        .expect("scenario inside the tank");
    let mut search_locator = Locator::new(&search_setup);
    assert!(search_locator.locate(&long, &hints).verdict.fix().is_some());
    c.bench_function("locate (search window, 12.5 s recording)", |b| {
        b.iter(|| black_box(search_locator.locate(black_box(&long), &hints)))
    });

    let chirp = Chirp::localization(&config.setup());
    let mut filter = MatchedFilter::new(&chirp, samples.len());
    c.bench_function("matched filter: coarse envelope", |b| {
        b.iter(|| filter.coarse(black_box(&samples)))
    });

    let mut detector = ArrivalDetector::new(&config.setup(), &filter);
    c.bench_function("arrivals (coarse envelope + path resolution)", |b| {
        b.iter(|| black_box(detector.detect(&mut filter, black_box(&samples), &hints).is_ok()))
    });

    let arrivals = detector
        .detect(&mut filter, &samples, &hints)
        .expect("chirps found")
        .clone();
    // One chirp refitted with the paths predicted at the true position (the pipeline does
    // this for each heard chirp, `detection.refine_passes` times).
    let first = match arrivals.speakers[0] {
        SpeakerArrival::Heard(a) => a.sample,
        SpeakerArrival::Missing { .. } => panic!("speaker 0 heard"),
    };
    let mut paths = Vec::new();
    propagation::paths(
        &config.tank,
        config.speakers[0].position_m,
        RECEIVER_M,
        true,
        &mut paths,
    );
    let samples_per_m = config.fs() / config.sound_speed_m_s;
    let mut relative: Vec<f64> = paths
        .iter()
        .map(|p| (p.length_m - paths[0].length_m) * samples_per_m)
        .collect();
    relative.sort_by(f64::total_cmp);
    relative.dedup_by(|later, earlier| *later - *earlier < fishloc::core::refine::MIN_SEPARATION_SAMPLES);
    let refine_settings = RefineSettings {
        first_path_fraction: config.detection.first_path_fraction,
        path_threshold: f64::from(arrivals.noise_rms) * 10f64.powf(config.detection.threshold_db / 20.0),
        noise_rms: f64::from(arrivals.noise_rms),
    };
    let mut refiner = PathRefiner::new(&filter);
    c.bench_function("refine: one chirp", |b| {
        b.iter(|| black_box(refiner.refine(&filter, black_box(&samples), first, &relative, &refine_settings)))
    });

    // Filled here, not only inside the pseudoranges bench, so that the solution bench has them
    // when a filter skips that one.
    let mut measurements = Vec::new();
    pseudorange::measurements(&config.setup(), &hints, &arrivals, &mut measurements);
    c.bench_function("pseudoranges", |b| {
        b.iter(|| pseudorange::measurements(&config.setup(), &hints, black_box(&arrivals), &mut measurements))
    });

    let settings = SolverSettings::new(&config.setup());
    c.bench_function("solution (Bancroft + weighted least squares)", |b| {
        b.iter(|| black_box(solution::solve(&settings, black_box(&measurements)).is_ok()))
    });

    // Six speakers, one pseudorange 1 m off: the residual test fails and each speaker is excluded
    // in turn, so this times seven fits and their chi-square quantiles.
    let mut six = settings.clone();
    six.speakers.extend([[0.0, -3.3, 0.6], [-0.5, 0.4, 2.65]]);
    let faulty: Vec<Measurement> = six
        .speakers
        .iter()
        .enumerate()
        .map(|(speaker, &s)| Measurement {
            speaker,
            pseudorange_m: distance(RECEIVER_M, s) + if speaker == 2 { 1.0 } else { 0.0 },
            sigma_m: 0.03,
        })
        .collect();
    let fix = solution::solve(&six, &faulty).expect("the faulty speaker is excluded");
    assert_eq!(fix.excluded, Some(2));
    c.bench_function("solution: six speakers, one faulty (residual test + exclusion)", |b| {
        b.iter(|| black_box(solution::solve(&six, black_box(&faulty)).is_ok()))
    });

    let sim = TankSimulator::new(&config.setup());
    let mut out = Vec::new();
    let scenario = Scenario {
        snr_db: 20.0,
        ..Scenario::at(RECEIVER_M)
    };
    c.bench_function("simulator: one 2.5 s window with multipath", |b| {
        b.iter(|| sim.render(black_box(&scenario), &mut out).is_ok())
    });
}

criterion_group!(benches, stages);
criterion_main!(benches);
