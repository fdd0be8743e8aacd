//! What every section's validation shares: the refusal it returns and the two number rules most
//! keys follow.

/// One refused value: the key as the file spells it and what is wrong with it. The caller turns
/// it into a [`super::ConfigError::Invalid`] naming the file.
#[derive(Debug)]
pub(super) struct Invalid {
    pub(super) key: String,
    pub(super) problem: String,
}

impl Invalid {
    pub(super) fn new(key: impl Into<String>, problem: impl Into<String>) -> Invalid {
        Invalid {
            key: key.into(),
            problem: problem.into(),
        }
    }
}

pub(super) fn positive(key: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("{v} must be a positive finite number")))
    }
}

pub(super) fn non_negative(key: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("{v} must be a finite number >= 0")))
    }
}

/// ALSA PCM plugin names a device string may start with (`aplay -L` lists them) but cpal 0.16
/// cannot open: it opens only "default" and its other built-in names, and each card by the name
/// ALSA reports for it (as `plughw:<index>`), nothing else.
const PCM_PREFIXES: [&str; 12] = [
    "hw:",
    "plughw:",
    "sysdefault:",
    "default:",
    "front:",
    "rear:",
    "side:",
    "surround",
    "iec958:",
    "hdmi:",
    "dmix:",
    "dsnoop:",
];

/// A device name cpal 0.16 can open: refuses an ALSA PCM string, saying what to write instead.
pub(super) fn cpal_device(key: &str, device: &str) -> Result<(), Invalid> {
    if device.trim().is_empty() {
        return Err(Invalid::new(key, "is empty; name an ALSA device such as \"default\""));
    }
    let pcm_string = PCM_PREFIXES.iter().any(|prefix| device.starts_with(prefix)) && device.contains(':');
    if pcm_string {
        return Err(Invalid::new(
            key,
            format!(
                "\"{device}\" is an ALSA PCM string, which cpal 0.16 cannot open; write the card's name as \
                 `aplay -l` shows it in brackets (ALSA cuts it at 31 characters, e.g. \
                 \"snd_rpi_googlevoicehat_soundcar\"), or \"default\" with pcm.!default pointing at the card \
                 in /etc/asound.conf"
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::cpal_device;

    #[test]
    fn cpal_device_names_pass_and_pcm_strings_are_refused_with_what_to_write() {
        for name in [
            "default",
            "pulse",
            "USB Audio Device",
            "snd_rpi_googlevoicehat_soundcar",
            "hw",
        ] {
            assert!(cpal_device("audio.device", name).is_ok(), "{name}");
        }
        for pcm in [
            "plughw:CARD=Device,DEV=0",
            "hw:1,0",
            "sysdefault:CARD=x",
            "surround40:CARD=x",
            "dmix:0",
        ] {
            let refused = cpal_device("transmit.device", pcm).unwrap_err();
            assert_eq!(refused.key, "transmit.device");
            assert!(
                refused.problem.contains(pcm) && refused.problem.contains("aplay -l"),
                "{}",
                refused.problem
            );
        }
        assert!(cpal_device("audio.device", " ").is_err());
    }
}
