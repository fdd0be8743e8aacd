//! Speed of one tracking-filter cycle: predict over 10 s and four pseudoranges gated and applied
//! (the normal cycle), and a cycle with a reflection on one speaker and a depth (the gate's
//! exclusion passes run). `cargo bench --bench tracking`; figures in docs/PERFORMANCE.md.

use criterion::{black_box, criterion_group, criterion_main, BatchSize, Criterion};

use fishloc::config::Config;
use fishloc::core::geometry::distance;
use fishloc::core::solution::{solve, DepthMeasurement, Measurement, SolverSettings};
use fishloc::core::tracking::{CycleInput, Tracker, TrackingSettings, Verdict};

const RECEIVER_M: [f64; 3] = [0.77, -0.77, 1.87];
const SCHEDULED_M: f64 = 740.0;

/// Pseudoranges of a receiver at `at` with a clock offset of `offset_m`, small fixed errors.
fn pseudoranges(speakers: &[[f64; 3]], at: [f64; 3], offset_m: f64) -> Vec<Measurement> {
    let errors = [0.012, -0.021, 0.008, -0.015];
    speakers
        .iter()
        .enumerate()
        .map(|(speaker, &s)| Measurement {
            speaker,
            pseudorange_m: distance(at, s) + offset_m + SCHEDULED_M + errors[speaker % 4],
            sigma_m: 0.03,
        })
        .collect()
}

fn tracking(c: &mut Criterion) {
    let setup = Config::default().setup();
    let settings = TrackingSettings::new(&setup);
    let speakers = settings.speakers.clone();
    let mut tracker = Tracker::new(settings).unwrap();
    let solver = SolverSettings::new(&setup);
    for k in 0..20 {
        let m = pseudoranges(&speakers, RECEIVER_M, 0.1 * k as f64);
        let fix = solve(&solver, &m).unwrap();
        let input = CycleInput {
            elapsed_s: 10.0,
            scheduled_bias_m: SCHEDULED_M,
            sample_clock_ppm: 0.0,
            measurements: &m,
            depth: None,
        };
        tracker.cycle(&input, Some(&fix)).unwrap();
    }
    let moved = [RECEIVER_M[0] + 0.8, RECEIVER_M[1] - 0.5, RECEIVER_M[2] + 0.1];
    let clean = pseudoranges(&speakers, moved, 2.0);
    let mut reflected = clean.clone();
    reflected[1].pseudorange_m += 15.0 * 1480.0 / 48000.0;
    let depth = Some(DepthMeasurement {
        z_m: moved[2],
        sigma_m: 0.02,
    });
    let mut group = c.benchmark_group("tracking");
    for (name, measurements, depth, verdict) in [
        ("cycle_4_pseudoranges", &clean, None, Verdict::Updated),
        (
            "cycle_reflection_excluded_with_depth",
            &reflected,
            depth,
            Verdict::Excluded,
        ),
    ] {
        let input = CycleInput {
            elapsed_s: 10.0,
            scheduled_bias_m: SCHEDULED_M,
            sample_clock_ppm: 0.0,
            measurements,
            depth,
        };
        assert_eq!(tracker.clone().cycle(&input, None).unwrap().verdict, verdict, "{name}");
        group.bench_function(name, |b| {
            b.iter_batched_ref(
                || tracker.clone(),
                |t| black_box(t.cycle(black_box(&input), None).unwrap().verdict),
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, tracking);
criterion_main!(benches);
