//! The MS5837's arithmetic, apart from the bus: PROM words → [`Calibration`] (CRC-4 checked),
//! and the two ADC results D1 (pressure) and D2 (temperature) → a [`DepthReading`] with the
//! datasheet's first- and second-order temperature compensation. Pure: no device, no clock.
//!
//! Sources: TE Connectivity's datasheets MS5837-30BA (rev. C2, 12/2019, p. 11: "Pressure and
//! temperature calculation") and MS5837-02BA (09/2017, p. 7), and for the second-order terms
//! and the CRC-4 (AN520) Blue Robotics' reference library, ms5837-python (`ms5837.py`,
//! `_calculate` and `_crc4`, "cribbed from datasheet"). Integer arithmetic as the datasheet
//! recommends; its divisions by 2^n are arithmetic shifts (they round towards −∞, which is
//! what reproduces the worked examples' TEMP = 1981 for the 30BA).

use super::DepthReading;

/// The two models Blue Robotics sells: Bar30 and Bar02. Their PROM layout and commands are the
/// same; the compensation's scale factors and second-order terms differ.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// MS5837-30BA (Bar30): 0–30 bar, 0.1 mbar per count of P.
    Bar30,
    /// MS5837-02BA (Bar02): 0.3–1.2 bar calibrated (10 m of water), 0.01 mbar per count.
    Bar02,
}

impl Variant {
    /// The factory's version field (PROM word 0, bits 11..5) of this model, as Blue Robotics'
    /// Arduino library lists it: 0x1A for the 30BA26, 0x00 and 0x15 for the 02BA01 and 02BA21.
    pub fn version_ids(self) -> &'static [u16] {
        match self {
            Variant::Bar30 => &[0x1A],
            Variant::Bar02 => &[0x00, 0x15],
        }
    }

    /// Highest absolute pressure (Pa) a reading may show: the 30BA's range, and for the 02BA
    /// the Bar02's rated 10 m of water (2 bar). Beyond it the reading is not believed.
    fn max_pressure_pa(self) -> f64 {
        match self {
            Variant::Bar30 => 30e5,
            Variant::Bar02 => 2e5,
        }
    }
}

/// The ADC's oversampling ratio: resolution against conversion time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Oversampling {
    Osr256,
    Osr512,
    Osr1024,
    Osr2048,
    Osr4096,
    Osr8192,
}

impl Oversampling {
    pub const ALL: [Oversampling; 6] = [
        Oversampling::Osr256,
        Oversampling::Osr512,
        Oversampling::Osr1024,
        Oversampling::Osr2048,
        Oversampling::Osr4096,
        Oversampling::Osr8192,
    ];

    /// The ratio as a number (256..8192), `None` for any other number.
    pub fn from_ratio(ratio: u16) -> Option<Oversampling> {
        Oversampling::ALL.into_iter().find(|o| o.ratio() == ratio)
    }

    pub fn ratio(self) -> u16 {
        256 << (self as u16)
    }

    /// The D1 (pressure) conversion command; D2's is 0x10 above it.
    pub fn convert_d1_command(self) -> u8 {
        0x40 + 2 * self as u8
    }

    pub fn convert_d2_command(self) -> u8 {
        0x50 + 2 * self as u8
    }

    /// How long to wait before reading the ADC: 2.5 µs per unit of ratio (Blue Robotics'
    /// margin over the datasheets' maxima, e.g. 18.08 ms at 8192 for the 30BA).
    pub fn conversion_time_us(self) -> u32 {
        u32::from(self.ratio()) * 5 / 2
    }
}

/// Why the PROM's words are not a calibration.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CalibrationError {
    #[error(
        "every PROM word reads {word:#06x}: no MS5837 is answering (check the wiring and the \
         I2C address)"
    )]
    NoDevice { word: u16 },
    #[error(
        "PROM CRC mismatch: word 0 stores {stored:#x}, the words give {computed:#x} (a corrupt \
         read or another device at this address)"
    )]
    Crc { stored: u8, computed: u8 },
}

/// Why two ADC results give no reading.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConversionError {
    #[error(
        "the ADC returned 0 for {which}: the conversion had not finished (or was never started) \
         when it was read"
    )]
    NotReady { which: &'static str },
    #[error("{which} = {value:#x} is not a 24-bit ADC result")]
    NotAdc { which: &'static str, value: u32 },
    #[error(
        "the reading ({pressure_pa:.0} Pa, {temperature_c:.2} °C) is outside what the sensor \
         measures (0 to {max_pressure_pa:.0} Pa, -40 to 85 °C)"
    )]
    Implausible {
        pressure_pa: f64,
        temperature_c: f64,
        max_pressure_pa: f64,
    },
}

/// The six factory coefficients C1..C6 and the version field of a PROM that passed its CRC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Calibration {
    /// C1..C6 at indices 0..5.
    pub coefficients: [u16; 6],
    /// PROM word 0, bits 11..5: which model the factory says this is.
    pub version: u16,
}

/// The datasheet's CRC-4 (AN520) over PROM words 0..6 with word 0's CRC nibble cleared and an
/// eighth word of 0.
pub fn crc4(words: &[u16; 7]) -> u8 {
    let mut remainder: u16 = 0;
    for byte_index in 0..16 {
        let word = match byte_index / 2 {
            0 => words[0] & 0x0FFF,
            7 => 0,
            i => words[i],
        };
        remainder ^= if byte_index % 2 == 1 { word & 0x00FF } else { word >> 8 };
        for _ in 0..8 {
            remainder = if remainder & 0x8000 != 0 {
                (remainder << 1) ^ 0x3000
            } else {
                remainder << 1
            };
        }
    }
    (remainder >> 12) as u8
}

impl Calibration {
    /// PROM words 0..6 (addresses 0xA0..0xAC) as read: word 0 holds the CRC (bits 15..12) and
    /// the version (bits 11..5), words 1..6 C1..C6.
    pub fn from_prom(words: &[u16; 7]) -> Result<Calibration, CalibrationError> {
        // An absent device reads as all ones (SDA pulled up) or all zeros, and zeros pass the CRC.
        if words.iter().all(|&w| w == words[0]) {
            return Err(CalibrationError::NoDevice { word: words[0] });
        }
        let stored = (words[0] >> 12) as u8;
        let computed = crc4(words);
        if stored != computed {
            return Err(CalibrationError::Crc { stored, computed });
        }
        let mut coefficients = [0; 6];
        coefficients.copy_from_slice(&words[1..]);
        Ok(Calibration {
            coefficients,
            version: (words[0] >> 5) & 0x7F,
        })
    }

    /// Pressure and temperature from D1 and D2 (24-bit ADC results), compensated to second order.
    pub fn reading(&self, variant: Variant, d1: u32, d2: u32) -> Result<DepthReading, ConversionError> {
        for (which, value) in [("D1 (pressure)", d1), ("D2 (temperature)", d2)] {
            if value == 0 {
                return Err(ConversionError::NotReady { which });
            }
            if value > 0xFF_FFFF {
                return Err(ConversionError::NotAdc { which, value });
            }
        }
        let (temp, pressure) = self.compensate(variant, i64::from(d1), i64::from(d2));
        let reading = DepthReading {
            pressure_pa: match variant {
                // P counts 0.1 mbar = 10 Pa on the 30BA, 0.01 mbar = 1 Pa on the 02BA.
                Variant::Bar30 => pressure as f64 * 10.0,
                Variant::Bar02 => pressure as f64,
            },
            temperature_c: temp as f64 / 100.0,
        };
        let max_pressure_pa = variant.max_pressure_pa();
        if !(reading.pressure_pa > 0.0
            && reading.pressure_pa <= max_pressure_pa
            && (-40.0..=85.0).contains(&reading.temperature_c))
        {
            return Err(ConversionError::Implausible {
                pressure_pa: reading.pressure_pa,
                temperature_c: reading.temperature_c,
                max_pressure_pa,
            });
        }
        Ok(reading)
    }

    /// TEMP (0.01 °C) and P (the variant's counts) after second-order compensation. No term
    /// overflows i64 for any coefficients and 24-bit inputs: |dT| < 2^25, |SENS| < 2^35, so
    /// D1 · SENS < 2^59.
    fn compensate(&self, variant: Variant, d1: i64, d2: i64) -> (i64, i64) {
        let [c1, c2, c3, c4, c5, c6] = self.coefficients.map(i64::from);
        let dt = d2 - (c5 << 8);
        let temp = 2000 + ((dt * c6) >> 23);
        let (mut off, mut sens) = match variant {
            Variant::Bar30 => ((c2 << 16) + ((c4 * dt) >> 7), (c1 << 15) + ((c3 * dt) >> 8)),
            Variant::Bar02 => ((c2 << 17) + ((c4 * dt) >> 6), (c1 << 16) + ((c3 * dt) >> 7)),
        };
        let cold = (temp - 2000) * (temp - 2000);
        let (ti, offi, sensi) = match variant {
            Variant::Bar30 if temp < 2000 => {
                let very_cold = if temp < -1500 { (temp + 1500) * (temp + 1500) } else { 0 };
                (
                    (3 * dt * dt) >> 33,
                    ((3 * cold) >> 1) + 7 * very_cold,
                    ((5 * cold) >> 3) + 4 * very_cold,
                )
            }
            Variant::Bar30 => ((2 * dt * dt) >> 37, cold >> 4, 0),
            Variant::Bar02 if temp < 2000 => ((11 * dt * dt) >> 35, (31 * cold) >> 3, (63 * cold) >> 5),
            Variant::Bar02 => (0, 0, 0),
        };
        off -= offi;
        sens -= sensi;
        let shift = match variant {
            Variant::Bar30 => 13,
            Variant::Bar02 => 15,
        };
        (temp - ti, (((d1 * sens) >> 21) - off) >> shift)
    }
}

/// A 24-bit ADC result as the sensor sends it, most significant byte first.
pub fn adc_value(bytes: [u8; 3]) -> u32 {
    u32::from_be_bytes([0, bytes[0], bytes[1], bytes[2]])
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    /// The datasheets' typical coefficients C1..C6, PROM word 0 built from the model's version
    /// field and the CRC-4 that Blue Robotics' `_crc4` (ms5837-python) gives for these words.
    const PROM_30BA: [u16; 7] = [0x9340, 34982, 36352, 20328, 22354, 26646, 26146];
    const PROM_02BA: [u16; 7] = [0x52A0, 46372, 43981, 29059, 27842, 31553, 28165];

    fn calibration(prom: &[u16; 7]) -> Calibration {
        Calibration::from_prom(prom).unwrap()
    }

    #[test]
    fn a_good_prom_gives_its_coefficients_and_version() {
        let c = calibration(&PROM_30BA);
        assert_eq!(c.coefficients, [34982, 36352, 20328, 22354, 26646, 26146]);
        assert!(Variant::Bar30.version_ids().contains(&c.version));
        assert!(Variant::Bar02.version_ids().contains(&calibration(&PROM_02BA).version));
    }

    #[test]
    fn every_single_bit_flip_fails_the_crc() {
        for word in 0..7 {
            for bit in 0..16 {
                let mut prom = PROM_30BA;
                prom[word] ^= 1 << bit;
                let e = Calibration::from_prom(&prom).unwrap_err();
                assert!(matches!(e, CalibrationError::Crc { .. }), "word {word} bit {bit}: {e}");
            }
        }
        let e = Calibration::from_prom(&[0x1340, 34982, 36352, 20328, 22354, 26646, 26146]).unwrap_err();
        assert_eq!(e, CalibrationError::Crc { stored: 1, computed: 9 });
        assert!(e.to_string().contains("CRC mismatch"), "{e}");
    }

    #[test]
    fn an_absent_device_is_named_not_taken_for_a_calibration() {
        for word in [0x0000, 0xFFFF] {
            let e = Calibration::from_prom(&[word; 7]).unwrap_err();
            assert_eq!(e, CalibrationError::NoDevice { word });
            assert!(e.to_string().contains("no MS5837 is answering"), "{e}");
        }
    }

    /// The worked examples: MS5837-30BA datasheet p. 11, D1 = 4958179, D2 = 6815414 →
    /// TEMP = 1981 (19.81 °C), P = 39998 (3999.8 mbar); MS5837-02BA datasheet p. 7,
    /// D1 = 6465444, D2 = 8077636 → TEMP = 2000 (20.00 °C), P = 110002 (1100.02 mbar). The
    /// 30BA's second-order terms at 19.81 °C move neither figure; the 02BA has none at 20 °C.
    #[test]
    fn the_datasheets_worked_examples() {
        let c30 = calibration(&PROM_30BA);
        assert_eq!(c30.compensate(Variant::Bar30, 4958179, 6815414), (1981, 39998));
        let r = c30.reading(Variant::Bar30, 4958179, 6815414).unwrap();
        assert_eq!((r.pressure_pa, r.temperature_c), (399_980.0, 19.81));
        let c02 = calibration(&PROM_02BA);
        assert_eq!(c02.compensate(Variant::Bar02, 6465444, 8077636), (2000, 110002));
        let r = c02.reading(Variant::Bar02, 6465444, 8077636).unwrap();
        assert_eq!((r.pressure_pa, r.temperature_c), (110_002.0, 20.0));
    }

    /// Every branch of the second-order compensation against Blue Robotics' ms5837-python
    /// `_calculate` (floating point) for the datasheets' coefficients and D1, with D2 moved:
    /// (D2, its °C and mbar). Integer truncation moves the last digit at most.
    #[test]
    fn second_order_compensation_matches_the_reference_library() {
        let cases = [
            // 30BA low (< 20 °C), very low (< -15 °C) and high temperature.
            (Variant::Bar30, &PROM_30BA, 4958179, 6_400_000, 6.2462, 3933.906),
            (Variant::Bar30, &PROM_30BA, 4958179, 5_500_000, -27.2832, 3782.721),
            (Variant::Bar30, &PROM_30BA, 4958179, 7_200_000, 31.7803, 4062.380),
            // 02BA low temperature (its only second-order branch) and high (none).
            (Variant::Bar02, &PROM_02BA, 6465444, 7_700_000, 6.8667, 1068.428),
            (Variant::Bar02, &PROM_02BA, 6465444, 8_400_000, 30.8257, 1126.087),
        ];
        for (variant, prom, d1, d2, celsius, mbar) in cases {
            let c = calibration(prom);
            let (temp, _) = c.compensate(variant, d1, d2);
            let r = c.reading(variant, d1 as u32, d2 as u32).unwrap();
            let count_mbar = if variant == Variant::Bar30 { 0.1 } else { 0.01 };
            assert!((r.temperature_c - celsius).abs() <= 0.01, "{d2}: {temp} vs {celsius}");
            assert!(
                (r.pressure_pa / 100.0 - mbar).abs() <= 1.5 * count_mbar,
                "{d2}: {} vs {mbar}",
                r.pressure_pa / 100.0
            );
        }
        // The second order matters where it should: 13 °C below 20 the 30BA moves ~0.6 °C.
        let first_order_c = 6.866_358; // the reference library's TEMP before its second order
        let r = calibration(&PROM_30BA)
            .reading(Variant::Bar30, 4958179, 6_400_000)
            .unwrap();
        assert!((r.temperature_c - first_order_c).abs() > 0.5, "{r:?}");
    }

    #[test]
    fn unfinished_or_impossible_conversions_are_refused_by_name() {
        let c = calibration(&PROM_30BA);
        let e = c.reading(Variant::Bar30, 0, 6815414).unwrap_err();
        assert_eq!(e, ConversionError::NotReady { which: "D1 (pressure)" });
        let e = c.reading(Variant::Bar30, 4958179, 0).unwrap_err();
        assert!(e.to_string().contains("D2 (temperature)"), "{e}");
        let e = c.reading(Variant::Bar30, 1 << 24, 6815414).unwrap_err();
        assert!(matches!(e, ConversionError::NotAdc { .. }), "{e}");
        // The 30BA's example pressure is 4 bar, beyond what a Bar02 reports.
        let e = calibration(&PROM_02BA)
            .reading(Variant::Bar02, 0xFF_FFFF, 8077636)
            .unwrap_err();
        assert!(e.to_string().contains("outside what the sensor measures"), "{e}");
    }

    #[test]
    fn commands_and_waits_follow_the_ratio() {
        assert_eq!(Oversampling::from_ratio(4096), Some(Oversampling::Osr4096));
        assert_eq!(Oversampling::from_ratio(4000), None);
        assert_eq!(Oversampling::Osr256.convert_d1_command(), 0x40);
        assert_eq!(Oversampling::Osr8192.convert_d1_command(), 0x4A);
        assert_eq!(Oversampling::Osr8192.convert_d2_command(), 0x5A);
        assert_eq!(Oversampling::Osr8192.conversion_time_us(), 20_480);
        assert_eq!(adc_value([0x4B, 0xA7, 0xE3]), 4958179);
    }

    /// The overflow bound of `compensate`, at its corners: every coefficient 0 or 0xFFFF, D1 and
    /// D2 at their extremes (overflow checks are on in tests).
    #[test]
    fn extreme_coefficients_and_adc_results_do_not_overflow() {
        for corner in 0..64u32 {
            let coefficients: [u16; 6] = std::array::from_fn(|i| if corner >> i & 1 == 1 { 0xFFFF } else { 0 });
            let c = Calibration {
                coefficients,
                version: 0,
            };
            for (d1, d2) in [(1, 1), (1, 0xFF_FFFF), (0xFF_FFFF, 1), (0xFF_FFFF, 0xFF_FFFF)] {
                for variant in [Variant::Bar30, Variant::Bar02] {
                    let _ = c.reading(variant, d1, d2);
                }
            }
        }
    }

    proptest! {
        /// Any PROM given a matching CRC, any 24-bit D1 and D2: a reading inside the sensor's
        /// range or a named refusal, never a panic.
        #[test]
        fn any_calibration_and_conversion_decode_or_refuse(
            words in any::<[u16; 7]>(),
            d1 in 0u32..=0xFF_FFFF,
            d2 in 0u32..=0xFF_FFFF,
        ) {
            let mut prom = words;
            prom[0] = (prom[0] & 0x0FFF) | (u16::from(crc4(&prom)) << 12);
            if let Ok(c) = Calibration::from_prom(&prom) {
                for variant in [Variant::Bar30, Variant::Bar02] {
                    match c.reading(variant, d1, d2) {
                        Ok(r) => {
                            prop_assert!(r.pressure_pa > 0.0 && r.pressure_pa <= variant.max_pressure_pa());
                            prop_assert!((-40.0..=85.0).contains(&r.temperature_c));
                        }
                        Err(e) => prop_assert!(!e.to_string().is_empty()),
                    }
                }
            }
        }
    }
}
