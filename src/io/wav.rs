//! WAV files: the always-built file edge (recordings in, simulated recordings out).
//!
//! Reads 16/24/32-bit integer and 32-bit float PCM, any channel count, scaled to [-1, 1];
//! everything else (8-bit, 64-bit float, compressed) is refused with a reason naming the file.
//! Writes the simulator's formats: 16-bit mono, 32-bit float mono, and the ICS43434's own
//! layout -- S32_LE stereo frames, 24 significant bits, microphone in the left slot.

use std::io::Read;
use std::path::{Path, PathBuf};

use crate::config::Config;
use crate::core::capture::{self, CaptureInfo};

#[derive(Debug, thiserror::Error)]
pub enum WavError {
    #[error("{path}: cannot open: {source}")]
    Open { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a readable WAV file: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    #[error("{path}: unsupported sample format: {format} (use 16, 24 or 32-bit integer or 32-bit float PCM)")]
    Unsupported { path: PathBuf, format: String },
    #[error("{path}: truncated: the header promises {promised} samples but the data ends after {found}")]
    Truncated { path: PathBuf, promised: u64, found: u64 },
    #[error("{path}: sample rate is {found} Hz but the configuration expects {expected} Hz")]
    SampleRate { path: PathBuf, found: u32, expected: u32 },
    #[error("{path}: {source}")]
    Capture {
        path: PathBuf,
        source: capture::CaptureError,
    },
    #[error("{path}: cannot write: {reason}")]
    Write { path: PathBuf, reason: String },
}

/// A decoded WAV file: interleaved samples scaled to [-1, 1].
#[derive(Debug, Clone)]
pub struct WavAudio {
    pub channels: usize,
    pub sample_rate: u32,
    pub interleaved: Vec<f32>,
}

/// Sample layouts the simulator can write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputFormat {
    /// 16-bit integer, mono.
    S16,
    /// 32-bit float, mono.
    F32,
    /// 32-bit integer stereo with 24 significant bits, microphone in the left slot (ICS43434).
    S32Stereo,
}

impl OutputFormat {
    /// Every format with the name it is given on the command line.
    pub const NAMES: [(&'static str, OutputFormat); 3] = [
        ("s16", OutputFormat::S16),
        ("f32", OutputFormat::F32),
        ("s32-stereo", OutputFormat::S32Stereo),
    ];
}

impl std::str::FromStr for OutputFormat {
    type Err = String;

    fn from_str(name: &str) -> Result<Self, Self::Err> {
        let names = || Self::NAMES.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ");
        Self::NAMES
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, f)| *f)
            .ok_or_else(|| format!("unknown format `{name}` (one of: {})", names()))
    }
}

/// Samples reserved up front at most: the header's count is not trusted for allocation, so a
/// lying header costs nothing and the buffer grows only with data actually read.
const MAX_PREALLOCATED_SAMPLES: u64 = 1 << 21;

/// Reads any supported WAV file.
pub fn read(path: &Path) -> Result<WavAudio, WavError> {
    let file = std::fs::File::open(path).map_err(|source| WavError::Open {
        path: path.into(),
        source,
    })?;
    read_from(std::io::BufReader::new(file), path)
}

/// Decodes a WAV stream; `label` names it in errors (the file's path, or any name for an
/// in-memory stream).
pub fn read_from<R: Read>(reader: R, label: &Path) -> Result<WavAudio, WavError> {
    let path = label;
    let reader = hound::WavReader::new(reader).map_err(|e| classify(path, e))?;
    let spec = reader.spec();
    let format = match (spec.sample_format, spec.bits_per_sample) {
        (hound::SampleFormat::Int, 16 | 24 | 32) | (hound::SampleFormat::Float, 32) => spec.sample_format,
        (f, bits) => {
            return Err(WavError::Unsupported {
                path: path.into(),
                format: format!("{bits}-bit {f:?}"),
            })
        }
    };
    if spec.channels == 0 {
        return Err(WavError::Corrupt {
            path: path.into(),
            reason: "zero channels".into(),
        });
    }
    let promised = u64::from(reader.len());
    let mut interleaved = Vec::with_capacity(promised.min(MAX_PREALLOCATED_SAMPLES) as usize);
    let mut found = 0u64;
    let truncated = |found| WavError::Truncated {
        path: path.into(),
        promised,
        found,
    };
    match format {
        hound::SampleFormat::Float => {
            for s in reader.into_samples::<f32>() {
                interleaved.push(s.map_err(|_| truncated(found))?);
                found += 1;
            }
        }
        hound::SampleFormat::Int => {
            let scale = 1.0 / f64::from(1u32 << (spec.bits_per_sample - 1));
            for s in reader.into_samples::<i32>() {
                interleaved.push((f64::from(s.map_err(|_| truncated(found))?) * scale) as f32);
                found += 1;
            }
        }
    }
    if found < promised {
        return Err(truncated(found));
    }
    Ok(WavAudio {
        channels: usize::from(spec.channels),
        sample_rate: spec.sample_rate,
        interleaved,
    })
}

const HOUND_SHORT_READ: &str = "Failed to read enough bytes.";
const HOUND_FLOAT_WIDTH: &str = "bits per sample is not 32";

fn classify(path: &Path, e: hound::Error) -> WavError {
    match e {
        // hound reports a short header as `Other` with this text, std as `UnexpectedEof`.
        hound::Error::IoError(source)
            if source.kind() == std::io::ErrorKind::UnexpectedEof || source.to_string() == HOUND_SHORT_READ =>
        {
            WavError::Corrupt {
                path: path.into(),
                reason: "file ends inside the header".into(),
            }
        }
        // hound's only refusal of an IEEE float header: a width other than 32 bits.
        hound::Error::FormatError(HOUND_FLOAT_WIDTH) => WavError::Unsupported {
            path: path.into(),
            format: "IEEE float that is not 32-bit (e.g. 64-bit float)".into(),
        },
        hound::Error::Unsupported => WavError::Unsupported {
            path: path.into(),
            format: "a format hound cannot decode".into(),
        },
        other => WavError::Corrupt {
            path: path.into(),
            reason: other.to_string(),
        },
    }
}

/// Reads a recording for the locator: checks the sample rate, picks the microphone channel and
/// removes DC, into `out`.
pub fn read_recording(path: &Path, config: &Config, out: &mut Vec<f32>) -> Result<CaptureInfo, WavError> {
    recording(read(path)?, path, config, out)
}

/// [`read_recording`] from a WAV stream; `label` names it in errors.
pub fn read_recording_from<R: Read>(
    reader: R,
    label: &Path,
    config: &Config,
    out: &mut Vec<f32>,
) -> Result<CaptureInfo, WavError> {
    recording(read_from(reader, label)?, label, config, out)
}

fn recording(audio: WavAudio, path: &Path, config: &Config, out: &mut Vec<f32>) -> Result<CaptureInfo, WavError> {
    if audio.sample_rate != config.sample_rate_hz {
        return Err(WavError::SampleRate {
            path: path.into(),
            found: audio.sample_rate,
            expected: config.sample_rate_hz,
        });
    }
    capture::to_mono(&audio.interleaved, audio.channels, config.capture.channel, out).map_err(|source| {
        WavError::Capture {
            path: path.into(),
            source,
        }
    })
}

/// Reads a mono chirp template at the expected rate.
pub fn read_template(path: &Path, sample_rate: u32) -> Result<Vec<f32>, WavError> {
    let audio = read(path)?;
    if audio.sample_rate != sample_rate {
        return Err(WavError::SampleRate {
            path: path.into(),
            found: audio.sample_rate,
            expected: sample_rate,
        });
    }
    if audio.channels != 1 {
        return Err(WavError::Corrupt {
            path: path.into(),
            reason: format!("a template must be mono, not {} channels", audio.channels),
        });
    }
    if audio.interleaved.iter().all(|&v| v == 0.0) {
        return Err(WavError::Capture {
            path: path.into(),
            source: capture::CaptureError::Empty,
        });
    }
    Ok(audio.interleaved)
}

/// Writes mono samples in [-1, 1] (clamped) in `format`.
pub fn write_mono(path: &Path, samples: &[f32], sample_rate: u32, format: OutputFormat) -> Result<(), WavError> {
    let (channels, bits, sample_format) = match format {
        OutputFormat::S16 => (1, 16, hound::SampleFormat::Int),
        OutputFormat::F32 => (1, 32, hound::SampleFormat::Float),
        OutputFormat::S32Stereo => (2, 32, hound::SampleFormat::Int),
    };
    let spec = hound::WavSpec {
        channels,
        sample_rate,
        bits_per_sample: bits,
        sample_format,
    };
    let write_err = |e: hound::Error| WavError::Write {
        path: path.into(),
        reason: e.to_string(),
    };
    let mut w = hound::WavWriter::create(path, spec).map_err(write_err)?;
    for &v in samples {
        let v = v.clamp(-1.0, 1.0);
        match format {
            OutputFormat::S16 => w.write_sample((v * 32767.0).round() as i16),
            OutputFormat::F32 => w.write_sample(v),
            OutputFormat::S32Stereo => {
                // 24 significant bits, left-justified in the 32-bit slot as the I2S mic sends them.
                let s24 = (f64::from(v) * 8_388_607.0).round() as i32;
                w.write_sample(s24 << 8).and_then(|_| w.write_sample(0i32))
            }
        }
        .map_err(write_err)?;
    }
    w.finalize().map_err(write_err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let samples: Vec<f32> = (0..1000).map(|i| 0.5 * (i as f32 * 0.1).sin()).collect();
        for (format, tol) in [
            (OutputFormat::S16, 1e-4),
            (OutputFormat::F32, 1e-7),
            (OutputFormat::S32Stereo, 1e-6),
        ] {
            let p = dir.path().join(format!("{format:?}.wav"));
            write_mono(&p, &samples, 48000, format).unwrap();
            let audio = read(&p).unwrap();
            let channels = if format == OutputFormat::S32Stereo { 2 } else { 1 };
            assert_eq!(audio.channels, channels);
            let mono: Vec<f32> = audio.interleaved.iter().step_by(channels).copied().collect();
            assert_eq!(mono.len(), samples.len());
            for (a, b) in mono.iter().zip(&samples) {
                assert!((a - b).abs() < tol, "{format:?}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn bad_files_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let empty = dir.path().join("empty.wav");
        std::fs::write(&empty, b"").unwrap();
        let e = read(&empty).unwrap_err().to_string();
        assert!(e.contains("empty.wav"), "{e}");

        let good = dir.path().join("good.wav");
        write_mono(&good, &[0.1; 4800], 48000, OutputFormat::S16).unwrap();
        let bytes = std::fs::read(&good).unwrap();
        let cut = dir.path().join("cut.wav");
        std::fs::write(&cut, &bytes[..bytes.len() - 1001]).unwrap();
        assert!(
            matches!(read(&cut), Err(WavError::Truncated { .. })),
            "{:?}",
            read(&cut)
        );

        let missing = dir.path().join("missing.wav");
        assert!(matches!(read(&missing), Err(WavError::Open { .. })));

        let eight = dir.path().join("eight.wav");
        let spec = hound::WavSpec {
            channels: 1,
            sample_rate: 48000,
            bits_per_sample: 8,
            sample_format: hound::SampleFormat::Int,
        };
        let mut w = hound::WavWriter::create(&eight, spec).unwrap();
        w.write_sample(3i8).unwrap();
        w.finalize().unwrap();
        assert!(matches!(read(&eight), Err(WavError::Unsupported { .. })));
    }

    #[test]
    fn wrong_sample_rate_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("44k.wav");
        write_mono(&p, &[0.1; 100], 44100, OutputFormat::S16).unwrap();
        let mut out = Vec::new();
        let e = read_recording(&p, &Config::default(), &mut out).unwrap_err();
        assert!(
            matches!(
                e,
                WavError::SampleRate {
                    found: 44100,
                    expected: 48000,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("44k.wav"));
    }
}
