//! Fuzz target: arbitrary PROM words and ADC bytes → the MS5837's decoding
//! (`Calibration::from_prom`, then `Calibration::reading` for both models). Nothing may panic or
//! overflow (the fuzz build keeps overflow checks on); a calibration is only accepted with its
//! CRC; an accepted reading is finite and inside the sensor's range, and the pressure it gives
//! turns into a finite z.
#![no_main]

use arbitrary::Arbitrary;
use fishloc::config::Config;
use fishloc::robot::depth::ms5837::{adc_value, crc4, Calibration, Variant};
use libfuzzer_sys::fuzz_target;

#[derive(Debug, Arbitrary)]
struct Input {
    prom: [u16; 7],
    d1: [u8; 3],
    d2: [u8; 3],
}

fuzz_target!(|input: Input| {
    let Ok(calibration) = Calibration::from_prom(&input.prom) else {
        return;
    };
    assert_eq!(crc4(&input.prom), (input.prom[0] >> 12) as u8);
    let config = Config::default();
    let water = config.depth.expect("the template has [depth]").water_column(&config.tank, 101_325.0, 100.0, 30.0);
    for variant in [Variant::Bar30, Variant::Bar02] {
        match calibration.reading(variant, adc_value(input.d1), adc_value(input.d2)) {
            Ok(reading) => {
                assert!(reading.pressure_pa > 0.0 && reading.pressure_pa <= 30e5, "{reading:?}");
                assert!((-40.0..=85.0).contains(&reading.temperature_c), "{reading:?}");
                assert!(water.microphone_z_m(reading.pressure_pa).is_finite());
            }
            Err(e) => assert!(!e.to_string().is_empty()),
        }
    }
});
