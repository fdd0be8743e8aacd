//! `fishloc calibrate`: recordings of one rig → a pulse calibration file.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use fishloc::config::Config;
use fishloc::core::arrivals::LocateHints;
use fishloc::core::calibrate::{calibrate, CalibrationRecording, Contribution};
use fishloc::core::pulse_calibration::PositionSource;
use fishloc::io::pulse_calibration_file;
use fishloc::io::wav;

/// Reads `recordings` and where each was made (`positions`), learns each speaker's pulse
/// and writes the calibration to `output`; stderr says what each recording gave.
pub fn run(
    config: &Config,
    config_path: Option<&Path>,
    positions: &Path,
    drift_ppm: f64,
    recordings: &[PathBuf],
    output: &Path,
) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(positions).with_context(|| format!("cannot read {}", positions.display()))?;
    let known = pulse_calibration_file::parse_positions(&text, &positions.display().to_string())?;
    let mut samples = Vec::with_capacity(recordings.len());
    let mut captures = Vec::with_capacity(recordings.len());
    let mut where_made = Vec::with_capacity(recordings.len());
    let mut reader = wav::RecordingReader::default();
    for path in recordings {
        let mut out = Vec::with_capacity(config.window_samples());
        let info = reader.read(path, config, &mut out)?;
        if info.clipped_samples > 0 {
            eprintln!(
                "fishloc: {}: {} samples clipped; its clipped chirps are not used",
                path.display(),
                info.clipped_samples
            );
        }
        samples.push(out);
        captures.push(info);
        let position = position_of(&known, path)
            .with_context(|| format!("{} has no line in {}", path.display(), positions.display()))?;
        where_made.push(Some(position));
    }
    let inputs: Vec<CalibrationRecording> = samples
        .iter()
        .zip(&where_made)
        .zip(&captures)
        .map(|((s, &p), capture)| CalibrationRecording {
            samples: s,
            known_position_m: p,
            capture: Some(capture),
        })
        .collect();
    let mut hints = LocateHints::from_setup(&config.setup());
    hints.sample_clock_ppm = drift_ppm;
    let (calibration, contributions) = match calibrate(&config.setup(), &inputs, &hints) {
        Ok(done) => done,
        Err((e, contributions)) => {
            report(recordings, &contributions);
            bail!("no calibration: {e}");
        }
    };
    report(recordings, &contributions);
    let header = format!(
        "fishloc calibrate {}: each speaker's received pulse, learnt from {} of {} recordings\n\
         with positions {}{}; config {}, sample-clock hint {drift_ppm} ppm.\n\
         Name it as chirp.calibration in the rig's config (docs/ACCURACY.md, \"Learning each speaker's pulse\").",
        env!("CARGO_PKG_VERSION"),
        calibration.recordings,
        recordings.len(),
        match calibration.positions {
            PositionSource::Known => "known",
            PositionSource::Fixes => "from their own fixes",
        },
        match calibration.positions {
            PositionSource::Known => " (each speaker's delay learnt too)",
            PositionSource::Fixes => " (shapes only)",
        },
        config_path.map_or("built-in".to_string(), |p| p.display().to_string()),
    );
    pulse_calibration_file::write(output, &calibration, &header)?;
    let chirps: Vec<String> = calibration
        .speaker
        .iter()
        .map(|s| format!("{} {}", s.name, s.chirps))
        .collect();
    eprintln!(
        "fishloc: wrote {} ({}; chirps per speaker: {})",
        output.display(),
        calibration.checksum(),
        chirps.join(", ")
    );
    Ok(())
}

/// Where `path` was made: the positions line naming it as given, or else by its file name.
fn position_of(list: &[(String, [f64; 3])], path: &Path) -> Option<[f64; 3]> {
    let given = path.display().to_string();
    let name = path.file_name().map(|n| n.to_string_lossy().to_string());
    list.iter()
        .find(|(f, _)| *f == given)
        .or_else(|| list.iter().find(|(f, _)| Some(f) == name.as_ref()))
        .map(|&(_, p)| p)
}

/// One stderr line per recording that gave nothing, and why.
fn report(recordings: &[PathBuf], contributions: &[Contribution]) {
    for (path, c) in recordings.iter().zip(contributions) {
        if let Contribution::Unused(why) = c {
            eprintln!("fishloc: {}: not used: {why}", path.display());
        }
    }
}
