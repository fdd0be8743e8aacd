//! Fuzz target: arbitrary text → `Config::from_toml_str`, and → `FinsConfig::from_config_text`
//! (`fishloc fins-off`'s reading of `[fins]` alone). Both must return, an accepted config must be
//! one the pipeline can be built from without an unbounded allocation or loop (the search
//! window of `[acquisition]` included), and every accepted config's `[fins]` is accepted alone
//! too, with the same pins. An accepted `[depth]` gives an MS5837 ratio and a water column that
//! turns a pressure into a finite z. An accepted `[nmea]` has an address and a talker, and puts
//! any point of the tank at a finite latitude, longitude and altitude; an accepted `[chrony]` an
//! absolute socket path that fits a `sockaddr_un` and a sigma bound within (0, 10 ms]; an
//! accepted `[tracking]` makes a tracking filter.
#![no_main]

use fishloc::config::{Config, FinsConfig, MAX_SOLVER_ITERATIONS, MAX_WINDOW_SAMPLES};
use fishloc::robot::depth::ms5837::Oversampling;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    let fins = FinsConfig::from_config_text(text, "fuzz.toml");
    if let Err(e) = &fins {
        assert!(e.to_string().starts_with("config fuzz.toml: "), "{e}");
    }
    match Config::from_toml_str(text, "fuzz.toml") {
        Ok(config) => {
            let fins = fins.expect("a valid config's [fins] is valid alone");
            assert_eq!(
                [fins.tail_pin, fins.left_pin, fins.right_pin],
                [config.fins.tail_pin, config.fins.left_pin, config.fins.right_pin]
            );
            assert!(config.window_samples() <= MAX_WINDOW_SAMPLES);
            assert!(config.search_window_samples() <= MAX_WINDOW_SAMPLES);
            assert!(config.acquisition.lost_after_cycles >= 1);
            assert!(config.solver.max_iterations <= MAX_SOLVER_ITERATIONS);
            assert!(config.speakers.len() >= 4);
            assert!(config.speakers.iter().all(|s| s.position_m.iter().all(|v| v.is_finite())));
            if let Some(depth) = &config.depth {
                assert!(Oversampling::from_ratio(depth.oversampling).is_some());
                assert!(depth.sample_rate_hz > 0.0 && depth.sample_rate_hz.is_finite());
                let surface_pa = depth.surface_pressure_pa.unwrap_or(101_325.0);
                let water = depth.water_column(&config.tank, surface_pa, 100.0, depth.pressure_sigma_pa);
                let fix = water.fix(surface_pa + 20_000.0, 20.0, 1);
                assert!(fix.microphone_z_m.is_finite() && fix.microphone_z_sigma_m.is_finite());
            }
            if let Some(nmea) = &config.nmea {
                let (_, _) = (nmea.socket_address(), nmea.talker_id());
                let origin = nmea.origin();
                for corner in [[-50.0, -50.0, -10.0], [50.0, 50.0, 10.0]] {
                    let p = origin.geodetic(corner);
                    assert!(p.latitude_deg.abs() < 90.0, "{p:?}");
                    assert!((-180.0..180.0).contains(&p.longitude_deg), "{p:?}");
                    assert!(p.altitude_m.is_finite(), "{p:?}");
                }
            }
            // An accepted [tracking] builds a filter.
            fishloc::core::tracking::Tracker::new(config.tracking.settings(&config.setup()))
                .expect("a valid config's [tracking] makes a filter");
            if let Some(chrony) = &config.chrony {
                assert!(chrony.socket.starts_with('/') && chrony.socket.len() <= 107);
                assert!(chrony.max_sigma_s > 0.0 && chrony.max_sigma_s <= 0.01);
            }
        }
        Err(e) => assert!(e.to_string().starts_with("config fuzz.toml: "), "{e}"),
    }
});
