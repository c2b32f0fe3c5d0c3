//! Recording the bus as JSON lines, and reading a recording back.
//!
//! Format: one [`Envelope`] per line, in publication order, each carrying its `schema` version.
//! The writer runs on its own thread so a slow disk never delays a publisher.

use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use crate::envelope::{Envelope, SCHEMA_VERSION};

const FLUSH_WHEN_IDLE: Duration = Duration::from_millis(200);

/// Writes the envelopes of a bus tap to a JSON-lines file from a background thread.
#[derive(Debug)]
pub struct Recorder {
    writer: JoinHandle<io::Result<u64>>,
    path: PathBuf,
}

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("cannot create recording {path}: {source}")]
    Create { path: PathBuf, source: io::Error },
    #[error("cannot write recording {path}: {source}")]
    Write { path: PathBuf, source: io::Error },
    #[error("cannot read recording {path}: {source}")]
    Read { path: PathBuf, source: io::Error },
    #[error("{path} line {line}: expected a bus envelope as JSON: {source}")]
    Malformed { path: PathBuf, line: usize, source: serde_json::Error },
    #[error("{path} line {line}: a number is too large for its field: expected a finite value")]
    OutOfRange { path: PathBuf, line: usize },
    #[error("{path} line {line}: schema version {found} is not supported (expected {SCHEMA_VERSION})")]
    Version { path: PathBuf, line: usize, found: u16 },
}

impl Recorder {
    /// Creates (or truncates) `path` and writes everything `tap` receives (see [`Bus::tap`](crate::Bus::tap)).
    pub fn start(path: &Path, tap: mpsc::Receiver<Arc<Envelope>>) -> Result<Recorder, RecordingError> {
        let file = File::create(path).map_err(|source| RecordingError::Create { path: path.to_owned(), source })?;
        let writer = std::thread::Builder::new()
            .name("bus-recorder".into())
            .spawn(move || write_lines(BufWriter::new(file), &tap))
            .map_err(|source| RecordingError::Create { path: path.to_owned(), source })?;
        Ok(Recorder { writer, path: path.to_owned() })
    }

    /// Waits until the tap is closed ([`Bus::close_taps`](crate::Bus::close_taps)) and everything is on disk;
    /// returns the number of envelopes written.
    pub fn finish(self) -> Result<u64, RecordingError> {
        let written = self.writer.join().unwrap_or_else(|_| Err(io::Error::other("recorder thread panicked")));
        written.map_err(|source| RecordingError::Write { path: self.path, source })
    }
}

fn write_lines(mut out: BufWriter<File>, incoming: &mpsc::Receiver<Arc<Envelope>>) -> io::Result<u64> {
    let mut written = 0;
    loop {
        match incoming.recv_timeout(FLUSH_WHEN_IDLE) {
            Ok(envelope) => {
                serde_json::to_writer(&mut out, envelope.as_ref())?;
                out.write_all(b"\n")?;
                written += 1;
            }
            // A quiet bus flushes, so a crash loses at most the last moments.
            Err(mpsc::RecvTimeoutError::Timeout) => out.flush()?,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    out.flush()?;
    out.get_ref().sync_data()?;
    Ok(written)
}

/// Reads a whole recording, rejecting the first line that is not a supported envelope.
pub fn read_recording(path: &Path) -> Result<Vec<Envelope>, RecordingError> {
    let file = File::open(path).map_err(|source| RecordingError::Read { path: path.to_owned(), source })?;
    parse_recording(BufReader::new(file), path)
}

/// [`read_recording`] from any reader; `path` names it in errors.
pub fn parse_recording(mut source: impl BufRead, path: &Path) -> Result<Vec<Envelope>, RecordingError> {
    let mut envelopes = Vec::new();
    let mut line = Vec::new();
    for line_no in 1.. {
        line.clear();
        if source
            .read_until(b'\n', &mut line)
            .map_err(|source| RecordingError::Read { path: path.to_owned(), source })?
            == 0
        {
            break;
        }
        if line.trim_ascii().is_empty() {
            continue;
        }
        // Bytes, not text: a line that is not UTF-8 is a malformed envelope at its line.
        let envelope: Envelope = serde_json::from_slice(&line).map_err(|source| RecordingError::Malformed {
            path: path.to_owned(),
            line: line_no,
            source,
        })?;
        if envelope.schema != SCHEMA_VERSION {
            return Err(RecordingError::Version { path: path.to_owned(), line: line_no, found: envelope.schema });
        }
        // A number too large for an `f32` field reads as infinity, which JSON cannot write back
        // (it becomes null): refused, so replay reads only what a recorder could have written.
        let written_back = serde_json::to_vec(&envelope).ok().and_then(|bytes| serde_json::from_slice(&bytes).ok());
        if written_back.as_ref() != Some(&envelope) {
            return Err(RecordingError::OutOfRange { path: path.to_owned(), line: line_no });
        }
        envelopes.push(envelope);
    }
    Ok(envelopes)
}
