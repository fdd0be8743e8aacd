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
//!
//! Recordings that carry their start time (a sidecar or a timestamp in the name,
//! [`super::replay_time`]) are replayed by it instead ([`WavReplaySource::with_start_times`]):
//! each window gets what the recordings hold between its opening and its end, silence where none
//! does (a gap: the transmitter unheard, as the robot would have found it), so a search window
//! spans as many recordings as it covers. A recording without a time then follows the previous
//! one by a period.

use std::path::{Path, PathBuf};

use std::sync::Arc;

use super::{replay_time, AudioError, AudioSource, CaptureReport, CaptureWindow};
use crate::io::wav::{WavAudio, WavError};
use crate::robot::clock::Clock;

/// Replays recordings in order, one per capture window.
#[derive(Clone)]
pub struct WavReplaySource {
    recordings: Vec<PathBuf>,
    next: usize,
    looping: bool,
    timeline: Option<ReplayTimeline>,
    timed: Option<Timed>,
    /// The replay clock: a capture returns when its window has closed on it, as a live one does.
    clock: Option<Arc<dyn Clock>>,
}

impl std::fmt::Debug for WavReplaySource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WavReplaySource")
            .field("recordings", &self.recordings)
            .field("next", &self.next)
            .field("looping", &self.looping)
            .field("timeline", &self.timeline)
            .field("timed", &self.timed)
            .finish_non_exhaustive()
    }
}

/// Recordings placed by their start times on the receiver clock.
#[derive(Debug, Clone)]
struct Timed {
    starts_s: Vec<f64>,
    /// Frames of each recording once read (0 for one that could not be used).
    frames: Vec<Option<usize>>,
    /// Recordings before this one ended before the latest window opened.
    first_live: usize,
    /// The latest recording decoded, by index: a search window and the next may share it.
    decoded: Option<(usize, WavAudio)>,
    /// Channels of the recordings read so far, for a window of silence.
    channels: usize,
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
            timed: None,
            clock: None,
        })
    }

    /// The source for a replay through the daemon, its recordings timed by `timeline`.
    pub fn with_timeline(self, timeline: ReplayTimeline) -> WavReplaySource {
        WavReplaySource {
            timeline: Some(timeline),
            ..self
        }
    }

    /// Places the recordings by their start times ([`replay_time::start_time`]) when any has
    /// one; one without follows the previous by `period_s`. Unchanged when none has a time.
    /// Fails naming the file when a time cannot be read, the first recording has none while
    /// others do, a recording starts before the previous one, or the replay loops.
    pub fn with_start_times(self, period_s: f64) -> Result<WavReplaySource, AudioError> {
        let mut times = Vec::with_capacity(self.recordings.len());
        for path in &self.recordings {
            times.push(replay_time::start_time(path)?);
        }
        if times.iter().all(Option::is_none) {
            return Ok(self);
        }
        let refuse = |path: &Path, reason: String| AudioError::Replay {
            path: path.to_path_buf(),
            reason,
        };
        if self.looping {
            return Err(refuse(
                &self.recordings[0],
                "recordings with start times cannot loop (audio.replay_loop): their times do not repeat".into(),
            ));
        }
        let mut starts_s: Vec<f64> = Vec::with_capacity(times.len());
        for (path, time) in self.recordings.iter().zip(times) {
            let start_s = match (time, starts_s.last()) {
                (Some(t), _) => t,
                (None, Some(previous)) => previous + period_s,
                (None, None) => {
                    return Err(refuse(
                        path,
                        "the first recording has no start time while later ones have: give it a sidecar \
                         or a time in its name"
                            .into(),
                    ))
                }
            };
            if let Some(previous) = starts_s.last().filter(|&&p| start_s <= p) {
                return Err(refuse(
                    path,
                    format!("starts at {start_s:.3} s, not after the previous recording ({previous:.3} s)"),
                ));
            }
            starts_s.push(start_s);
        }
        let frames = vec![None; starts_s.len()];
        Ok(WavReplaySource {
            timed: Some(Timed {
                starts_s,
                frames,
                first_live: 0,
                decoded: None,
                channels: 1,
            }),
            ..self
        })
    }

    /// Each capture returns once its window has closed on `clock` (the replay clock), so the
    /// daemon's next window comes after it, as on the robot: a search window's 12.5 s pass.
    pub fn with_clock(self, clock: Arc<dyn Clock>) -> WavReplaySource {
        WavReplaySource {
            clock: Some(clock),
            ..self
        }
    }

    /// When the first recording began (receiver clock s), if the recordings carry times.
    pub fn first_start_s(&self) -> Option<f64> {
        self.timed.as_ref().map(|t| t.starts_s[0])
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

impl Timed {
    /// Recording `i`, decoded (or from the cache); a recording that cannot be used is given
    /// no frames, so it costs one window.
    fn audio(&mut self, recordings: &[PathBuf], i: usize, sample_rate: u32) -> Result<&WavAudio, AudioError> {
        if self.decoded.as_ref().is_none_or(|(k, _)| *k != i) {
            let path = &recordings[i];
            self.frames[i] = Some(0);
            let audio = crate::io::wav::read(path)?;
            if audio.sample_rate != sample_rate {
                return Err(WavError::SampleRate {
                    path: path.clone(),
                    found: audio.sample_rate,
                    expected: sample_rate,
                }
                .into());
            }
            self.frames[i] = Some(audio.interleaved.len() / audio.channels.max(1));
            self.channels = audio.channels;
            self.decoded = Some((i, audio));
        }
        Ok(&self.decoded.as_ref().expect("decoded above").1)
    }

    fn ends_s(&self, i: usize, fs: f64) -> Option<f64> {
        self.frames[i].map(|frames| self.starts_s[i] + frames as f64 / fs)
    }

    /// The window from every recording it overlaps, silence elsewhere.
    fn capture(
        &mut self,
        recordings: &[PathBuf],
        window: &CaptureWindow,
        out: &mut Vec<f32>,
    ) -> Result<CaptureReport, AudioError> {
        let fs = f64::from(window.sample_rate);
        let opens_s = window.start_local_s;
        let closes_s = opens_s + window.frames as f64 / fs;
        while self.first_live < recordings.len() {
            let i = self.first_live;
            if self.frames[i].is_none() {
                if let Err(e) = self.audio(recordings, i, window.sample_rate) {
                    self.first_live += 1;
                    return Err(e);
                }
            }
            if self.ends_s(i, fs).is_some_and(|end| end > opens_s) {
                break;
            }
            self.first_live += 1;
        }
        if self.first_live == recordings.len() {
            return Err(AudioError::Exhausted);
        }
        let overlapping: Vec<usize> = (self.first_live..recordings.len())
            .take_while(|&i| self.starts_s[i] < closes_s)
            .collect();
        let mut channels = None;
        for i in overlapping {
            let start_s = self.starts_s[i];
            let audio = self.audio(recordings, i, window.sample_rate)?;
            let ch = audio.channels;
            if *channels.get_or_insert(ch) != ch {
                return Err(AudioError::Replay {
                    path: recordings[i].clone(),
                    reason: format!("{ch} channel(s), unlike the recording before it in the window"),
                });
            }
            if out.is_empty() {
                out.resize(window.frames * ch, 0.0);
            }
            // Where the recording's first frame falls in the window (negative: before it opens).
            let at = ((start_s - opens_s) * fs).round() as i64;
            let skip = usize::try_from(-at).unwrap_or(0);
            let to = usize::try_from(at).unwrap_or(0).min(window.frames);
            let recorded = audio.interleaved.get(skip * ch..).unwrap_or_default();
            let n = (recorded.len() / ch).min(window.frames - to);
            out[to * ch..(to + n) * ch].copy_from_slice(&recorded[..n * ch]);
        }
        let channels = channels.unwrap_or(self.channels);
        if out.is_empty() {
            out.resize(window.frames * channels, 0.0);
        }
        Ok(CaptureReport {
            channels,
            frames: window.frames,
            overruns: 0,
            reopened: false,
        })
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
    /// Reads the next recording (or, timed, the window's part of the recordings), then waits on
    /// the replay clock, if given, for the window to close. A recording that cannot be used is
    /// skipped after its error is returned, so one bad file costs one cycle, not the rest of the
    /// replay.
    fn capture(&mut self, window: &CaptureWindow, out: &mut Vec<f32>) -> Result<CaptureReport, AudioError> {
        let captured = self.read_window(window, out);
        if let (Some(clock), Ok(_)) = (&self.clock, &captured) {
            clock.sleep_until_s(window.start_local_s + window.frames as f64 / f64::from(window.sample_rate));
        }
        captured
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

impl WavReplaySource {
    fn read_window(&mut self, window: &CaptureWindow, out: &mut Vec<f32>) -> Result<CaptureReport, AudioError> {
        out.clear();
        if let Some(timed) = &mut self.timed {
            return timed.capture(&self.recordings, window, out);
        }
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

    /// Recordings with times: each window (in time order, as the daemon asks) gets what they hold
    /// while it is open, silence in a gap, and a window over two recordings gets both.
    #[test]
    fn timed_recordings_fill_windows_by_time_with_silence_between() {
        let dir = tempfile::tempdir().unwrap();
        let names = ["20270115T080000Z.wav", "20270115T080010Z.wav", "20270115T080040Z.wav"];
        for (name, level) in names.iter().zip([0.1, 0.2, 0.3]) {
            write_level(dir.path(), name, level, 48_000);
        }
        // The third one's sidecar moves it 0.5 s later than its name says.
        std::fs::write(
            dir.path().join(format!("{}.json", names[2])),
            r#"{"start_utc": "2027-01-15T08:00:40.500Z"}"#,
        )
        .unwrap();
        let source = WavReplaySource::new(&[dir.path().to_path_buf()], false).unwrap();
        let mut source = source.with_start_times(10.0).unwrap();
        let start = source.first_start_s().unwrap();
        assert_eq!(start, 1.8e9);
        let mut out = Vec::new();
        let mut capture = |from_s: f64, seconds: f64| {
            let w = CaptureWindow {
                start_local_s: start + from_s,
                frames: (seconds * 48_000.0) as usize,
                sample_rate: 48_000,
            };
            let report = source.capture(&w, &mut out).map(|r| r.frames);
            (report, out.clone())
        };
        // Half a second into the first, and on into silence.
        let (frames, got) = capture(0.5, 1.0);
        assert_eq!(frames.unwrap(), 48_000);
        assert!(got[..24_000].iter().all(|&v| v == 0.1) && got[24_000..].iter().all(|&v| v == 0.0));
        // Between recordings: silence, not the next recording.
        let (_, got) = capture(5.0, 1.0);
        assert!(got.iter().all(|&v| v == 0.0));
        // A long window from the second recording over the gap into the third.
        let (frames, got) = capture(10.0, 31.0);
        assert_eq!(frames.unwrap(), 31 * 48_000);
        assert!(got[..48_000].iter().all(|&v| v == 0.2));
        assert!(got[48_000..30 * 48_000 + 24_000].iter().all(|&v| v == 0.0));
        assert!(got[30 * 48_000 + 24_000..].iter().all(|&v| v == 0.3));
        // After the last: exhausted.
        assert!(matches!(capture(42.0, 1.0).0, Err(AudioError::Exhausted)));
    }

    #[test]
    fn start_times_that_cannot_place_the_recordings_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let untimed = write_level(dir.path(), "first.wav", 0.1, 100);
        let timed = write_level(dir.path(), "20270115T080000Z.wav", 0.1, 100);
        let earlier = write_level(dir.path(), "x-20270115T075959Z.wav", 0.1, 100);
        let bad = write_level(dir.path(), "20270115T080000.wav", 0.1, 100);
        for (list, looping, says) in [
            (
                vec![untimed, timed.clone()],
                false,
                "first.wav: the first recording has no start time",
            ),
            (vec![timed.clone(), earlier], false, "x-20270115T075959Z.wav: starts at"),
            (vec![timed.clone()], true, "cannot loop"),
            (vec![bad], false, "has no zone"),
        ] {
            let e = WavReplaySource::new(&list, looping)
                .unwrap()
                .with_start_times(10.0)
                .unwrap_err()
                .to_string();
            assert!(e.contains(says), "{e}");
        }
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
