//! Result sinks: where the daemon's per-cycle records go.
//!
//! Input: one record per cycle, already serialised as a single JSON line (no newline).
//! Output: [`JsonlFile`] appends it to the results log with one `write_all` of the whole line
//! plus `'\n'` on a file opened with `O_APPEND`, then `fdatasync`s it before reporting success:
//! a `kill -9` lands between syscalls, never inside one line, and an acknowledged line is on the
//! disk. A write that fails part-way (disk full) is cut off again, so the log only ever holds
//! whole lines; a torn tail left by a power cut is cut off when the log is opened. Errors are
//! returned, not fatal: the loop logs them and keeps running (and retries the next line,
//! reopening the file).
//!
//! A new log is created `0640` (less what the umask removes): its group may read it, so a login
//! user added to the service's group (`fishloc`) can `tail` or `scp` the results.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    #[error("results log {path}: cannot open: {cause}")]
    Open { path: PathBuf, cause: std::io::Error },
    #[error("results log {path}: cannot write a line: {cause}")]
    Write { path: PathBuf, cause: std::io::Error },
    #[error("results log {path}: a record must be one line without a newline")]
    NotOneLine { path: PathBuf },
}

/// Somewhere to put one record per cycle.
pub trait ResultSink: Send {
    /// Stores `line` (one JSON record, no newline) durably, or says why it could not.
    fn write_line(&mut self, line: &str) -> Result<(), SinkError>;
    fn describe(&self) -> String;
}

/// Permissions of a new results log: the owner writes, the owner and its group read.
pub const RESULTS_LOG_MODE: u32 = 0o640;

/// The results log: a JSON-lines file, appended and synced line by line.
#[derive(Debug)]
pub struct JsonlFile {
    path: PathBuf,
    file: Option<File>,
    buffer: Vec<u8>,
}

impl JsonlFile {
    /// Opens (creating it and its folder if needed) the log at `path`, cutting off a torn tail.
    pub fn open(path: &Path) -> Result<JsonlFile, SinkError> {
        let mut sink = JsonlFile {
            path: path.to_path_buf(),
            file: None,
            buffer: Vec::with_capacity(4096),
        };
        sink.file = Some(sink.reopen()?);
        Ok(sink)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn reopen(&self) -> Result<File, SinkError> {
        let open_error = |source| SinkError::Open {
            path: self.path.clone(),
            cause: source,
        };
        if let Some(parent) = self.path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(open_error)?;
        }
        let mut file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .mode(RESULTS_LOG_MODE)
            .open(&self.path)
            .map_err(open_error)?;
        cut_torn_tail(&mut file).map_err(open_error)?;
        Ok(file)
    }
}

/// Truncates `file` after its last newline: bytes after it are a line that was never
/// acknowledged (a power cut or a failed write).
fn cut_torn_tail(file: &mut File) -> std::io::Result<()> {
    let len = file.metadata()?.len();
    let mut end = len;
    let mut chunk = [0u8; 4096];
    while end > 0 {
        let start = end.saturating_sub(chunk.len() as u64);
        let part = &mut chunk[..(end - start) as usize];
        file.seek(SeekFrom::Start(start))?;
        file.read_exact(part)?;
        if let Some(i) = part.iter().rposition(|&b| b == b'\n') {
            end = start + i as u64 + 1;
            break;
        }
        end = start;
    }
    if end != len {
        log::warn!("results log: cutting off a torn last line of {} bytes", len - end);
        file.set_len(end)?;
        file.sync_data()?;
    }
    Ok(())
}

impl ResultSink for JsonlFile {
    fn write_line(&mut self, line: &str) -> Result<(), SinkError> {
        if line.contains('\n') {
            return Err(SinkError::NotOneLine {
                path: self.path.clone(),
            });
        }
        let file = match self.file.take() {
            Some(file) => file,
            None => self.reopen()?,
        };
        self.buffer.clear();
        self.buffer.extend_from_slice(line.as_bytes());
        self.buffer.push(b'\n');
        let write_error = |source| SinkError::Write {
            path: self.path.clone(),
            cause: source,
        };
        let len_before = file.metadata().map_err(write_error)?.len();
        let written = (&file).write_all(&self.buffer).and_then(|()| file.sync_data());
        if let Err(e) = written {
            // Leave whole lines only; the next write reopens the file (it may have been replaced).
            if let Err(cut) = file.set_len(len_before) {
                log::error!(
                    "results log {}: cannot cut off a failed write: {cut}",
                    self.path.display()
                );
            }
            return Err(write_error(e));
        }
        self.file = Some(file);
        Ok(())
    }

    fn describe(&self) -> String {
        self.path.display().to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn appends_whole_lines_and_keeps_what_was_there() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/results.jsonl");
        let mut sink = JsonlFile::open(&path).unwrap();
        sink.write_line(r#"{"cycle":0}"#).unwrap();
        sink.write_line(r#"{"cycle":1}"#).unwrap();
        drop(sink);
        let mut sink = JsonlFile::open(&path).unwrap();
        sink.write_line(r#"{"cycle":2}"#).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, "{\"cycle\":0}\n{\"cycle\":1}\n{\"cycle\":2}\n");
        assert!(matches!(sink.write_line("a\nb"), Err(SinkError::NotOneLine { .. })));
    }

    /// This process's umask, from /proc (Linux >= 4.7).
    fn umask() -> Option<u32> {
        let status = std::fs::read_to_string("/proc/self/status").ok()?;
        let line = status.lines().find_map(|l| l.strip_prefix("Umask:"))?;
        u32::from_str_radix(line.trim(), 8).ok()
    }

    #[test]
    fn a_new_log_is_readable_by_its_group_and_no_one_else() {
        use std::os::unix::fs::PermissionsExt;
        let Some(umask) = umask() else {
            eprintln!("SKIPPED: no Umask in /proc/self/status");
            return;
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("results.jsonl");
        JsonlFile::open(&path).unwrap().write_line("{}").unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, RESULTS_LOG_MODE & !umask, "umask {umask:o}");
        // Under the unit's UMask= the log is owner rw, group r, others nothing.
        let unit = include_str!("../../systemd/fishloc.service");
        let unit_umask = unit
            .lines()
            .find_map(|l| l.strip_prefix("UMask="))
            .and_then(|m| u32::from_str_radix(m.trim(), 8).ok())
            .expect("the unit sets UMask=");
        assert_eq!(RESULTS_LOG_MODE & !unit_umask, 0o640, "UMask={unit_umask:o}");
    }

    #[test]
    fn a_torn_tail_is_cut_off_on_open() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("results.jsonl");
        let long_torn = "x".repeat(10_000);
        std::fs::write(&path, format!("{{\"cycle\":0}}\n{long_torn}")).unwrap();
        let mut sink = JsonlFile::open(&path).unwrap();
        sink.write_line(r#"{"cycle":1}"#).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "{\"cycle\":0}\n{\"cycle\":1}\n"
        );
        // A file holding nothing but a torn line ends up empty.
        std::fs::write(&path, "{\"cyc").unwrap();
        drop(JsonlFile::open(&path).unwrap());
        assert_eq!(std::fs::read(&path).unwrap(), b"");
    }

    #[test]
    fn an_unwritable_log_is_an_error_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        // A directory where the file should be.
        let path = dir.path().join("taken");
        std::fs::create_dir(&path).unwrap();
        let e = JsonlFile::open(&path).unwrap_err();
        assert!(e.to_string().contains("taken"), "{e}");
    }

    #[test]
    fn a_full_disk_is_a_write_error() {
        // /dev/full accepts opens and fails every write with ENOSPC.
        let full = Path::new("/dev/full");
        if !full.exists() {
            eprintln!("SKIPPED: no /dev/full");
            return;
        }
        let mut sink = JsonlFile {
            path: full.to_path_buf(),
            file: Some(OpenOptions::new().append(true).open(full).unwrap()),
            buffer: Vec::new(),
        };
        let e = sink.write_line(r#"{"cycle":0}"#).unwrap_err();
        assert!(matches!(e, SinkError::Write { .. }), "{e}");
    }
}
