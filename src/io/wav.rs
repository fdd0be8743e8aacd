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
    #[error("{path}: cannot open: {cause}")]
    Open { path: PathBuf, cause: std::io::Error },
    #[error("{path}: cannot read: {cause}")]
    Read { path: PathBuf, cause: std::io::Error },
    #[error("{path}: not a readable WAV file: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    #[error("{path}: unsupported sample format: {format} (use 16, 24 or 32-bit integer or 32-bit float PCM)")]
    Unsupported { path: PathBuf, format: String },
    #[error("{path}: truncated: the header promises {promised} samples but the data ends after {found}")]
    Truncated { path: PathBuf, promised: u64, found: u64 },
    #[error("{path}: sample rate is {found} Hz but the configuration expects {expected} Hz")]
    SampleRate { path: PathBuf, found: u32, expected: u32 },
    #[error("{path}: {cause}")]
    Capture {
        path: PathBuf,
        cause: capture::CaptureError,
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
        cause: source,
    })?;
    read_from(std::io::BufReader::new(file), path)
}

/// Decodes a WAV stream; `label` names it in errors (the file's path, or any name for an
/// in-memory stream).
pub fn read_from<R: Read>(reader: R, label: &Path) -> Result<WavAudio, WavError> {
    let mut interleaved = Vec::new();
    let (channels, sample_rate) = decode(reader, label, &mut Vec::new(), &mut interleaved)?;
    Ok(WavAudio {
        channels,
        sample_rate,
        interleaved,
    })
}

/// Decodes a WAV stream into `interleaved` (cleared first), using `bytes` for the raw data;
/// both keep their capacity for the next file. Returns the channel count and sample rate.
fn decode<R: Read>(
    reader: R,
    path: &Path,
    bytes: &mut Vec<u8>,
    interleaved: &mut Vec<f32>,
) -> Result<(usize, u32), WavError> {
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
    interleaved.clear();
    interleaved.reserve(promised.min(MAX_PREALLOCATED_SAMPLES) as usize);
    match (format, spec.bits_per_sample) {
        // 24-bit samples may be stored in 3 or 4 bytes, which hound does not expose: decoded by
        // its per-sample iterator (no recorder here writes them).
        (hound::SampleFormat::Int, 24) => read_by_sample(reader, path, promised, interleaved)?,
        _ => read_in_bulk(
            reader.into_inner(),
            format,
            spec.bits_per_sample,
            path,
            promised,
            bytes,
            interleaved,
        )?,
    }
    Ok((usize::from(spec.channels), spec.sample_rate))
}

/// Decodes the data chunk of a 16- or 32-bit file (the reader stands at its first byte) in one
/// read and one pass: hound's per-sample iterator cost more than locating the recording.
fn read_in_bulk<R: Read>(
    reader: R,
    format: hound::SampleFormat,
    bits: u16,
    path: &Path,
    promised: u64,
    bytes: &mut Vec<u8>,
    interleaved: &mut Vec<f32>,
) -> Result<(), WavError> {
    let width = usize::from(bits / 8);
    bytes.clear();
    bytes.reserve((promised.min(MAX_PREALLOCATED_SAMPLES) as usize) * width);
    reader
        .take(promised * width as u64)
        .read_to_end(bytes)
        .map_err(|source| WavError::Read {
            path: path.into(),
            cause: source,
        })?;
    let found = (bytes.len() / width) as u64;
    if found < promised {
        return Err(WavError::Truncated {
            path: path.into(),
            promised,
            found,
        });
    }
    // Integers scaled by a power of two in f32: rounding i to f32 and then scaling is the same
    // rounding of the same value as scaling exactly in f64 and then rounding.
    let int_scale = 1.0 / (1u64 << (bits - 1)) as f32;
    let samples = bytes.chunks_exact(width);
    match (format, width) {
        (hound::SampleFormat::Float, _) => {
            interleaved.extend(samples.map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])))
        }
        (hound::SampleFormat::Int, 2) => {
            interleaved.extend(samples.map(|b| f32::from(i16::from_le_bytes([b[0], b[1]])) * int_scale))
        }
        (hound::SampleFormat::Int, _) => {
            interleaved.extend(samples.map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32 * int_scale))
        }
    }
    Ok(())
}

/// Decodes sample by sample through hound (24-bit files).
fn read_by_sample<R: Read>(
    reader: hound::WavReader<R>,
    path: &Path,
    promised: u64,
    interleaved: &mut Vec<f32>,
) -> Result<(), WavError> {
    let scale = 1.0 / f64::from(1u32 << (reader.spec().bits_per_sample - 1));
    for s in reader.into_samples::<i32>() {
        let s = s.map_err(|_| WavError::Truncated {
            path: path.into(),
            promised,
            found: interleaved.len() as u64,
        })?;
        interleaved.push((f64::from(s) * scale) as f32);
    }
    Ok(())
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

/// Reads recordings for the locator: checks the sample rate, picks the microphone channel and
/// removes DC. It keeps its decode buffers, so reading many files allocates once.
#[derive(Debug, Default)]
pub struct RecordingReader {
    bytes: Vec<u8>,
    interleaved: Vec<f32>,
}

impl RecordingReader {
    /// Reads the recording at `path` into `out`.
    pub fn read(&mut self, path: &Path, config: &Config, out: &mut Vec<f32>) -> Result<CaptureInfo, WavError> {
        let file = std::fs::File::open(path).map_err(|source| WavError::Open {
            path: path.into(),
            cause: source,
        })?;
        self.read_from(std::io::BufReader::new(file), path, config, out)
    }

    /// [`RecordingReader::read`] from a WAV stream; `label` names it in errors.
    pub fn read_from<R: Read>(
        &mut self,
        reader: R,
        label: &Path,
        config: &Config,
        out: &mut Vec<f32>,
    ) -> Result<CaptureInfo, WavError> {
        let (channels, sample_rate) = decode(reader, label, &mut self.bytes, &mut self.interleaved)?;
        if sample_rate != config.sample_rate_hz {
            return Err(WavError::SampleRate {
                path: label.into(),
                found: sample_rate,
                expected: config.sample_rate_hz,
            });
        }
        capture::to_mono(&self.interleaved, channels, config.capture.channel, out).map_err(|source| WavError::Capture {
            path: label.into(),
            cause: source,
        })
    }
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
            cause: capture::CaptureError::Empty,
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

/// Writes interleaved frames in [-1, 1] (clamped) as 32-bit integers, as a capture device
/// delivered them: samples read from S32 frames come back bit for bit.
pub fn write_s32_interleaved(
    path: &Path,
    interleaved: &[f32],
    channels: u16,
    sample_rate: u32,
) -> Result<(), WavError> {
    let spec = hound::WavSpec {
        channels,
        sample_rate,
        bits_per_sample: 32,
        sample_format: hound::SampleFormat::Int,
    };
    let write_err = |e: hound::Error| WavError::Write {
        path: path.into(),
        reason: e.to_string(),
    };
    let mut w = hound::WavWriter::create(path, spec).map_err(write_err)?;
    for &v in interleaved {
        let s = (f64::from(v) * 2_147_483_648.0)
            .round()
            .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32;
        w.write_sample(s).map_err(write_err)?;
    }
    w.finalize().map_err(write_err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn s32_frames_round_trip_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("capture.wav");
        // 24-bit samples left-justified, and both extremes.
        let frames: Vec<f32> = [i32::MIN, i32::MAX & !0xff, 0, 5 << 8, -(1234 << 8), 77 << 8]
            .iter()
            .map(|&s| s as f32 / 2_147_483_648.0)
            .collect();
        write_s32_interleaved(&p, &frames, 2, 48000).unwrap();
        let audio = read(&p).unwrap();
        assert_eq!((audio.channels, audio.sample_rate), (2, 48000));
        assert_eq!(audio.interleaved, frames);
    }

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

    /// The bulk decoder against hound's sample-by-sample one on seeded random samples of every
    /// layout it decodes (full-scale extremes included).
    #[test]
    fn bulk_decoding_matches_hound_sample_by_sample() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for (bits, sample_format, channels) in [
            (16, hound::SampleFormat::Int, 1),
            (32, hound::SampleFormat::Int, 2),
            (24, hound::SampleFormat::Int, 1),
            (32, hound::SampleFormat::Float, 1),
        ] {
            let spec = hound::WavSpec {
                channels,
                sample_rate: 48000,
                bits_per_sample: bits,
                sample_format,
            };
            let mut file = std::io::Cursor::new(Vec::new());
            let mut w = hound::WavWriter::new(&mut file, spec).unwrap();
            let (min, max) = (-(1i64 << (bits - 1)), (1i64 << (bits - 1)) - 1);
            for i in 0..2000 {
                match sample_format {
                    hound::SampleFormat::Float => w.write_sample(rng.gen_range(-1.0f32..1.0)).unwrap(),
                    hound::SampleFormat::Int => {
                        let v = if i < 3 {
                            [min, max, 0][i]
                        } else {
                            rng.gen_range(min..=max)
                        };
                        w.write_sample(v as i32).unwrap()
                    }
                }
            }
            w.finalize().unwrap();
            let bytes = file.into_inner();
            let decoded = read_from(bytes.as_slice(), Path::new("mem.wav")).unwrap();
            let oracle = hound::WavReader::new(bytes.as_slice()).unwrap();
            let expected: Vec<f32> = match sample_format {
                hound::SampleFormat::Float => oracle.into_samples::<f32>().map(Result::unwrap).collect(),
                hound::SampleFormat::Int => {
                    let scale = 1.0 / f64::from(1u32 << (bits - 1));
                    oracle
                        .into_samples::<i32>()
                        .map(|s| (f64::from(s.unwrap()) * scale) as f32)
                        .collect()
                }
            };
            assert_eq!(decoded.channels, usize::from(channels));
            assert_eq!(
                decoded.interleaved.len(),
                expected.len(),
                "{bits}-bit {sample_format:?}"
            );
            for (a, b) in decoded.interleaved.iter().zip(&expected) {
                assert_eq!(a.to_bits(), b.to_bits(), "{bits}-bit {sample_format:?}: {a} vs {b}");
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
        let error = read(&missing).unwrap_err();
        assert!(matches!(error, WavError::Open { .. }));
        // The I/O error is in the message, so it is not also a `source()` (printed twice by `{:#}`).
        assert!(error.to_string().contains("os error 2"), "{error}");
        assert!(std::error::Error::source(&error).is_none());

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
        let e = RecordingReader::default()
            .read(&p, &Config::default(), &mut out)
            .unwrap_err();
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
