//! The default protocol decodes the authors' own transmitter files.

mod common;

use fishloc::config::{distance, Config};
use fishloc::core::arrivals::LocateHints;
use fishloc::core::pipeline::{Locator, Verdict};
use fishloc::core::signal::chirp::Chirp;
use fishloc::io::wav;

#[test]
fn reference_sequences_decode_to_the_true_position() {
    let Some(dir) = common::reference_dir() else { return };
    let config = Config::default();
    let mut locator = Locator::new(&config.setup());
    for file in ["10ms_chirp_seq.wav", "10ms_chirp_seq2.wav"] {
        let seq = wav::read(&dir.join(file)).unwrap();
        assert_eq!((seq.channels, seq.sample_rate), (4, 48000), "{file}");
        for receiver in [[0.77, -0.77, 1.87], [-1.9, 0.0, 1.23], [1.05, 1.05, 2.36]] {
            let start_s = 0.4871;
            let x = common::hear_transmission(&config, &seq, receiver, start_s, 12345);
            let outcome = locator.locate(&x, &LocateHints::from_setup(&config.setup()));
            let Verdict::Fix(s) = &outcome.verdict else {
                panic!("{file} at {receiver:?}: {:?}", outcome.verdict)
            };
            let err = distance(s.position_m, receiver);
            assert!(
                err < 0.01,
                "{file} at {receiver:?}: fix {:?} is {err} m off",
                s.position_m
            );
            assert!(
                (s.clock_bias_m / config.sound_speed_m_s - start_s).abs() < 2e-5,
                "{file}: bias {}",
                s.clock_bias_m
            );
        }
    }
}

#[test]
fn reference_template_is_the_default_chirp() {
    let Some(dir) = common::reference_dir() else { return };
    let template = wav::read_template(&dir.join("10ms_template.wav"), 48000).unwrap();
    let ours = Chirp::localization(&Config::default().setup());
    assert_eq!(template.len(), ours.len());
    let dot: f64 = template
        .iter()
        .zip(ours.samples())
        .map(|(a, b)| f64::from(*a) * f64::from(*b))
        .sum();
    let norm = |v: &[f32]| v.iter().map(|a| f64::from(*a).powi(2)).sum::<f64>().sqrt();
    let correlation = dot / (norm(&template) * norm(ours.samples()));
    assert!(correlation > 0.999, "correlation {correlation}");
}

#[test]
fn a_config_naming_the_reference_template_locates_too() {
    let Some(dir) = common::reference_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let text = fishloc::config::DEFAULT_TOML.replace(
        "template_wav = \"\"",
        &format!("template_wav = \"{}\"", dir.join("10ms_template.wav").display()),
    );
    let path = tmp.path().join("fishloc.toml");
    std::fs::write(&path, text).unwrap();
    let config = fishloc::io::config_file::load(&path).unwrap();
    assert_eq!(config.chirp.template.as_ref().map(Vec::len), Some(480));
    let seq = wav::read(&dir.join("10ms_chirp_seq.wav")).unwrap();
    let receiver = [-0.3, -1.58, 1.87];
    let x = common::hear_transmission(&config, &seq, receiver, 0.5, 12345);
    let outcome = Locator::new(&config.setup()).locate(&x, &LocateHints::from_setup(&config.setup()));
    let s = outcome.verdict.fix().expect("a fix");
    assert!(distance(s.position_m, receiver) < 0.01, "{:?}", s.position_m);
}
