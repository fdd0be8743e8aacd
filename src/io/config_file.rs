//! Reading a configuration file: its text, then the chirp template, pulse calibration and replay files it names,
//! relative to the file's folder.
//!
//! Input: a path. Output: a validated [`Config`] with `chirp.template` and `chirp.pulses` loaded (or, for
//! `fishloc fins-off`, its `[fins]` section alone), or a [`ConfigError`] naming the file and the key.

use std::path::Path;

use crate::config::{Config, ConfigError, FinsConfig};

/// Reads, parses and validates a config file, loading the chirp template it names.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let text = read(path)?;
    let label = path.display().to_string();
    let mut config = Config::from_toml_str(&text, &label)?;
    let base = path.parent().unwrap_or_else(|| Path::new("."));
    for entry in &mut config.audio.replay {
        *entry = base.join(&*entry).display().to_string();
    }
    if !config.chirp.template_wav.is_empty() {
        let template_path = base.join(&config.chirp.template_wav);
        let template = crate::io::wav::read_template(&template_path, config.sample_rate_hz).map_err(|e| {
            ConfigError::Template {
                path: label.clone(),
                message: e.to_string(),
            }
        })?;
        config.chirp.template = Some(template);
    }
    if !config.chirp.calibration.is_empty() {
        let calibration_path = base.join(&config.chirp.calibration);
        let names: Vec<&str> = config.speakers.iter().map(|s| s.name.as_str()).collect();
        let calibration = crate::io::pulse_calibration_file::read(&calibration_path, config.sample_rate_hz, &names)
            .map_err(|e| ConfigError::Calibration {
                path: label.clone(),
                message: e.to_string(),
            })?;
        config.chirp.calibration = calibration_path.display().to_string();
        config.chirp.pulses = Some(std::sync::Arc::new(calibration));
    }
    Ok(config)
}

/// Reads a config file's `[fins]` section alone (see [`FinsConfig::from_config_text`]).
pub fn load_fins(path: &Path) -> Result<FinsConfig, ConfigError> {
    FinsConfig::from_config_text(&read(path)?, &path.display().to_string())
}

fn read(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        cause: source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_replay_paths_follow_the_config_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("robot.toml");
        std::fs::write(
            &path,
            crate::config::DEFAULT_TOML.replace("replay = []", "replay = [\"rec\", \"/abs/x.wav\"]"),
        )
        .unwrap();
        let c = load(&path).unwrap();
        assert_eq!(c.audio.replay[0], dir.path().join("rec").display().to_string());
        assert_eq!(c.audio.replay[1], "/abs/x.wav");
    }
}
