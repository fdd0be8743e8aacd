//! WAV replay: an [`AudioSource`] that plays back recordings for bench testing.
//!
//! Input: WAV files, given one by one or as directories (whose `*.wav` files are taken in
//! file-name order), in the order listed. Output: one recording per [`AudioSource::capture`]
//! call, interleaved and scaled to [-1, 1] by [`crate::io::wav::read`], cut to the window's length;
//! [`AudioError::Exhausted`] after the last one unless looping. No pacing: a capture returns as
//! soon as the file is read, the daemon's own schedule (on a replay clock) sets the rhythm.
//!
//! Replayed through the daemon ([`WavReplaySource::with_timeline`]), each recording is taken to
//! have begun at the opening of an unmoved window ([`ReplayTimeline`]), and a window the drift
//! tracker moved by `c` gets the recording from `c` on, as a live capture opened `c` later
//! would: without it the tracker would see its own correction come back in every recording. The
//! frames moved past are missing at the end (a short capture); a window moved earlier than the
//! recording starts with silence for the difference, since the recording holds nothing before.

use std::path::{Path, PathBuf};

use super::{AudioError, AudioSource, CaptureReport, CaptureWindow};
use crate::io::wav::WavError;

/// Replays recordings in order, one per capture window.
#[derive(Debug, Clone)]
pub struct WavReplaySource {
    recordings: Vec<PathBuf>,
    next: usize,
    looping: bool,
    timeline: Option<ReplayTimeline>,
}

/// When the replayed recordings began on the receiver clock: each at the opening of a window
/// the tracker had not moved, `opens_s + k * period_s` for some period k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayTimeline {
    pub period_s: f64,
    /// An unmoved window's opening: `schedule.offset_s - capture.pre_roll_s`.
    pub opens_s: f64,
}

impl ReplayTimeline {
    /// How far `window` opens after the nearest unmoved opening (frames; negative: before).
    fn moved_frames(&self, window: &CaptureWindow) -> i64 {
        let moved_s = (window.start_local_s - self.opens_s).rem_euclid(self.period_s);
        let moved_s = if moved_s >= self.period_s / 2.0 {
            moved_s - self.period_s
        } else {
            moved_s
        };
        (moved_s * f64::from(window.sample_rate)).round() as i64
    }
}

impl WavReplaySource {
    /// Builds the play list: each entry is a WAV file or a directory of them.
    pub fn new(entries: &[PathBuf], looping: bool) -> Result<WavReplaySource, AudioError> {
        let mut recordings = Vec::new();
        for entry in entries {
            if entry.is_dir() {
                recordings.extend(wav_files_in(entry)?);
            } else {
                recordings.push(entry.clone());
            }
        }
        if recordings.is_empty() {
            return Err(AudioError::Replay {
                path: entries.first().cloned().unwrap_or_default(),
                reason: "no WAV recordings to replay".into(),
            });
        }
        Ok(WavReplaySource {
            recordings,
            next: 0,
            looping,
            timeline: None,
        })
    }

    /// The source for a replay through the daemon, its recordings timed by `timeline`.
    pub fn with_timeline(self, timeline: ReplayTimeline) -> WavReplaySource {
        WavReplaySource {
            timeline: Some(timeline),
            ..self
        }
    }

    /// The play list from the `[audio]` config section.
    pub fn from_config(audio: &crate::config::AudioConfig) -> Result<WavReplaySource, AudioError> {
        let entries: Vec<PathBuf> = audio.replay.iter().map(PathBuf::from).collect();
        WavReplaySource::new(&entries, audio.replay_loop)
    }

    /// The recordings in play order.
    pub fn recordings(&self) -> &[PathBuf] {
        &self.recordings
    }
}

fn wav_files_in(dir: &Path) -> Result<Vec<PathBuf>, AudioError> {
    let unreadable = |e: std::io::Error| AudioError::Replay {
        path: dir.to_path_buf(),
        reason: e.to_string(),
    };
    let mut files = Vec::new();
    for item in std::fs::read_dir(dir).map_err(unreadable)? {
        let path = item.map_err(unreadable)?.path();
        let is_wav = path.extension().is_some_and(|ext| ext.eq_ignore_ascii_case("wav"));
        if is_wav && path.is_file() {
            files.push(path);
        }
    }
    files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    if files.is_empty() {
        return Err(AudioError::Replay {
            path: dir.to_path_buf(),
            reason: "the directory holds no *.wav files".into(),
        });
    }
    Ok(files)
}

impl AudioSource for WavReplaySource {
    /// Reads the next recording. A recording that cannot be used is skipped after its error is
    /// returned, so one bad file costs one cycle, not the rest of the replay.
    fn capture(&mut self, window: &CaptureWindow, out: &mut Vec<f32>) -> Result<CaptureReport, AudioError> {
        out.clear();
        if self.next == self.recordings.len() {
            if !self.looping {
                return Err(AudioError::Exhausted);
            }
            self.next = 0;
        }
        let path = &self.recordings[self.next];
        self.next += 1;
        let audio = crate::io::wav::read(path)?;
        if audio.sample_rate != window.sample_rate {
            return Err(WavError::SampleRate {
                path: path.clone(),
                found: audio.sample_rate,
                expected: window.sample_rate,
            }
            .into());
        }
        let moved = self.timeline.map_or(0, |t| t.moved_frames(window));
        let skipped = usize::try_from(moved).unwrap_or(0);
        let silent = usize::try_from(-moved).unwrap_or(0).min(window.frames);
        let recorded = audio.interleaved.get(skipped * audio.channels..).unwrap_or_default();
        let heard = (recorded.len() / audio.channels).min(window.frames - silent);
        out.resize(silent * audio.channels, 0.0);
        out.extend_from_slice(&recorded[..heard * audio.channels]);
        let frames = silent + heard;
        Ok(CaptureReport {
            channels: audio.channels,
            frames,
            overruns: 0,
            reopened: false,
        })
    }

    fn describe(&self) -> String {
        let first = self
            .recordings
            .first()
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        format!(
            "WAV replay of {} recording(s) from {first}{}",
            self.recordings.len(),
            if self.looping { ", looping" } else { "" }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::wav::{write_mono, OutputFormat};

    fn window(frames: usize) -> CaptureWindow {
        CaptureWindow {
            start_local_s: 0.0,
            frames,
            sample_rate: 48000,
        }
    }

    /// A recording whose every sample is `level`, so the replay order is visible.
    fn write_level(dir: &Path, name: &str, level: f32, frames: usize) -> PathBuf {
        let path = dir.join(name);
        write_mono(&path, &vec![level; frames], 48000, OutputFormat::F32).unwrap();
        path
    }

    #[test]
    fn directory_replays_in_file_name_order_then_exhausts() {
        let dir = tempfile::tempdir().unwrap();
        write_level(dir.path(), "b.wav", 0.2, 100);
        write_level(dir.path(), "a.wav", 0.1, 100);
        write_level(dir.path(), "c.WAV", 0.3, 100);
        std::fs::write(dir.path().join("notes.txt"), "not audio").unwrap();
        let mut source = WavReplaySource::new(&[dir.path().to_path_buf()], false).unwrap();
        assert_eq!(source.recordings().len(), 3);
        let mut out = Vec::new();
        for level in [0.1, 0.2, 0.3] {
            let report = source.capture(&window(100), &mut out).unwrap();
            assert_eq!((report.channels, report.frames, report.overruns), (1, 100, 0));
            assert_eq!(out, vec![level; 100]);
        }
        assert!(matches!(
            source.capture(&window(100), &mut out),
            Err(AudioError::Exhausted)
        ));
        assert!(out.is_empty());
    }

    #[test]
    fn explicit_list_keeps_its_order_loops_and_cuts_to_the_window() {
        let dir = tempfile::tempdir().unwrap();
        let z = write_level(dir.path(), "z.wav", 0.5, 300);
        let a = write_level(dir.path(), "a.wav", -0.5, 50);
        let mut source = WavReplaySource::new(&[z, a], true).unwrap();
        let mut out = Vec::new();
        let mut got = Vec::new();
        for _ in 0..5 {
            let report = source.capture(&window(200), &mut out).unwrap();
            got.push((report.frames, out[0]));
        }
        assert_eq!(got, [(200, 0.5), (50, -0.5), (200, 0.5), (50, -0.5), (200, 0.5)]);
    }

    #[test]
    fn stereo_s32_recording_keeps_its_interleaving() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mic.wav");
        let mono: Vec<f32> = (0..480).map(|i| (i as f32 / 480.0) - 0.5).collect();
        write_mono(&path, &mono, 48000, OutputFormat::S32Stereo).unwrap();
        let mut source = WavReplaySource::new(&[path], false).unwrap();
        let mut out = Vec::new();
        let report = source.capture(&window(1000), &mut out).unwrap();
        assert_eq!((report.channels, report.frames), (2, 480));
        for (i, frame) in out.chunks_exact(2).enumerate() {
            assert!((frame[0] - mono[i]).abs() < 1e-6, "frame {i}");
            assert_eq!(frame[1], 0.0);
        }
    }

    #[test]
    fn wrong_rate_and_bad_file_cost_one_cycle_each() {
        let dir = tempfile::tempdir().unwrap();
        let slow = dir.path().join("1-slow.wav");
        write_mono(&slow, &[0.1; 100], 44100, OutputFormat::S16).unwrap();
        let broken = dir.path().join("2-broken.wav");
        std::fs::write(&broken, b"RIFF....").unwrap();
        write_level(dir.path(), "3-good.wav", 0.25, 100);
        let mut source = WavReplaySource::new(&[dir.path().to_path_buf()], false).unwrap();
        let mut out = Vec::new();
        let e = source.capture(&window(100), &mut out).unwrap_err();
        assert!(
            matches!(
                e,
                AudioError::Wav(WavError::SampleRate {
                    found: 44100,
                    expected: 48000,
                    ..
                })
            ),
            "{e}"
        );
        let e = source.capture(&window(100), &mut out).unwrap_err().to_string();
        assert!(e.contains("2-broken.wav"), "{e}");
        source.capture(&window(100), &mut out).unwrap();
        assert_eq!(out, vec![0.25; 100]);
    }

    /// A window the tracker moved gets the recording from where that window opens.
    #[test]
    fn a_timeline_gives_a_moved_window_the_recording_from_its_opening() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ramp.wav");
        let ramp: Vec<f32> = (0..1000).map(|i| i as f32 / 1000.0).collect();
        write_mono(&path, &ramp, 48000, OutputFormat::F32).unwrap();
        let timeline = ReplayTimeline {
            period_s: 10.0,
            opens_s: 9.5,
        };
        let mut source = WavReplaySource::new(&[path], true).unwrap().with_timeline(timeline);
        let mut out = Vec::new();
        // 100 frames late, 50 frames early, on time, all in later periods.
        for (start_local_s, first, frames) in [
            (1e9 + 9.5 + 100.0 / 48000.0, ramp[100], 900),
            (1e9 + 29.5 - 50.0 / 48000.0, 0.0, 1000),
            (1e9 + 19.5, ramp[0], 1000),
        ] {
            let w = CaptureWindow {
                start_local_s,
                frames: 1000,
                sample_rate: 48000,
            };
            let report = source.capture(&w, &mut out).unwrap();
            assert_eq!(report.frames, frames, "{start_local_s}");
            assert_eq!(out.len(), frames);
            assert!((out[0] - first).abs() < 1e-6, "{start_local_s}: {}", out[0]);
        }
        // Early: 50 frames of silence, then the recording from its first sample.
        let w = CaptureWindow {
            start_local_s: 1e9 + 29.5 - 50.0 / 48000.0,
            frames: 1000,
            sample_rate: 48000,
        };
        source.capture(&w, &mut out).unwrap();
        assert!(out[..50].iter().all(|&v| v == 0.0));
        assert!((out[51] - ramp[1]).abs() < 1e-6);
    }

    #[test]
    fn empty_or_missing_play_lists_are_refused_naming_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let e = WavReplaySource::new(&[dir.path().to_path_buf()], false)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&dir.path().display().to_string()) && e.contains("no *.wav"),
            "{e}"
        );
        let e = WavReplaySource::new(&[], false).unwrap_err().to_string();
        assert!(e.contains("no WAV recordings"), "{e}");

        let missing = dir.path().join("missing.wav");
        let mut source = WavReplaySource::new(&[missing], false).unwrap();
        let e = source.capture(&window(10), &mut Vec::new()).unwrap_err().to_string();
        assert!(e.contains("missing.wav"), "{e}");
    }
}
