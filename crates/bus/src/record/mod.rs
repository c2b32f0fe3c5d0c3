//! Recording the bus, and reading a recording back. The file's extension chooses the format:
//!
//! - `.jsonl`: one [`Envelope`] per line, in publication order, each carrying its `schema` version
//!   ([`jsonl`]);
//! - `.mcap`: MCAP, the format of ROS 2 bags that Foxglove and Lichtblick open, on the channels a
//!   viewer sees ([`channels`]): one per event kind with a JSON Schema generated from the types,
//!   each message the whole envelope so replay loses nothing, the views' and the log ([`mcap`]).
//!
//! The writer runs on its own thread so a slow disk never delays a publisher. It flushes at least
//! every [`FLUSH_EVERY`] (and when the bus is quiet), so a crash loses at most the last moments.
//! Reading tells the formats apart by their first bytes, not the name.

use std::fs::File;
use std::io::{self, BufReader, BufWriter};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use crate::envelope::{Envelope, SCHEMA_VERSION};

pub mod channels;
pub mod jsonl;
pub mod mcap;

/// The longest a recorded envelope waits in memory before it is handed to the disk.
pub const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// Writes the envelopes of a bus tap to a recording from a background thread.
#[derive(Debug)]
pub struct Recorder {
    writer: JoinHandle<Result<u64, RecordingError>>,
    path: PathBuf,
}

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The recording's name ends in neither `.jsonl` nor `.mcap`, so no format could be chosen.
    #[error("cannot record to {path}: expected a file name ending in .jsonl or .mcap")]
    UnknownFormat {
        /// The recording asked for.
        path: PathBuf,
    },
    /// The file could not be created, its MCAP header written, or the writer thread started.
    #[error("cannot create recording {path}: {source}")]
    Create {
        /// The recording being started.
        path: PathBuf,
        /// What the file system or the thread spawn said.
        source: io::Error,
    },
    /// Writing, flushing or syncing failed on the writer thread (or that thread panicked).
    #[error("cannot write recording {path}: {source}")]
    Write {
        /// The recording being written.
        path: PathBuf,
        /// What the disk said.
        source: io::Error,
    },
    /// The file could not be read back.
    #[error("cannot read recording {path}: {source}")]
    Read {
        /// The recording being read.
        path: PathBuf,
        /// What the file system said.
        source: io::Error,
    },
    /// A JSON-lines record that does not parse as an [`Envelope`].
    #[error("{path} line {line}: expected a bus envelope as JSON: {source}")]
    Malformed {
        /// The recording being read.
        path: PathBuf,
        /// The offending line, counted from 1.
        line: usize,
        /// Why the JSON is not an envelope.
        source: serde_json::Error,
    },
    /// A JSON-lines record with a number too large for its field, which a recorder could not have written.
    #[error("{path} line {line}: a number is too large for its field: expected a finite value")]
    OutOfRange {
        /// The recording being read.
        path: PathBuf,
        /// The offending line, counted from 1.
        line: usize,
    },
    /// A JSON-lines record written under another envelope schema version.
    #[error("{path} line {line}: schema version {found} is not supported (expected {SCHEMA_VERSION})")]
    Version {
        /// The recording being read.
        path: PathBuf,
        /// The offending line, counted from 1.
        line: usize,
        /// The `schema` the record carries.
        found: u16,
    },
    /// A file that starts like MCAP but whose records cannot be read.
    #[error("{path}: not a readable MCAP file: {source}")]
    Mcap {
        /// The recording being read.
        path: PathBuf,
        /// What the MCAP reader said.
        source: ::mcap::McapError,
    },
    /// An MCAP message that is not a supported envelope on its event's channel.
    #[error("{path} message {index} on {topic}: {problem}")]
    MalformedMessage {
        /// The recording being read.
        path: PathBuf,
        /// The message's place among all the file's messages, every channel counted, from 1.
        index: usize,
        /// Its channel's topic, or `channel <id>` when the channel was never announced.
        topic: String,
        /// What is wrong with it (not JSON, wrong schema version, wrong channel, …).
        problem: String,
    },
}

/// The formats a recording can have.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// One envelope as JSON per line (`.jsonl`).
    JsonLines,
    /// MCAP with a channel per event kind, the views, the log and the camera (`.mcap`).
    Mcap,
}

impl Format {
    /// The format `path`'s extension asks for.
    pub fn of(path: &Path) -> Result<Format, RecordingError> {
        match path.extension().and_then(|extension| extension.to_str()) {
            Some("jsonl") => Ok(Format::JsonLines),
            Some("mcap") => Ok(Format::Mcap),
            _ => Err(RecordingError::UnknownFormat { path: path.to_owned() }),
        }
    }
}

/// Where the writer thread puts envelopes.
trait Sink {
    fn write(&mut self, envelope: &Envelope) -> io::Result<()>;
    /// Writes a log line, if the format keeps them (JSON lines keep the bus only).
    fn write_log(&mut self, _line: &channels::LogLine) -> io::Result<()> {
        Ok(())
    }
    /// Writes a camera snapshot, if the format keeps them.
    fn write_snapshot(&mut self, _snapshot: &channels::CameraSnapshot) -> io::Result<()> {
        Ok(())
    }
    fn flush(&mut self) -> io::Result<()>;
    /// Writes what ends the file and syncs it.
    fn finish(self: Box<Self>) -> io::Result<()>;
}

impl Recorder {
    /// Creates (or truncates) `path` and writes everything `tap` receives (see
    /// [`Bus::tap`](crate::Bus::tap)), in the format its extension names; an MCAP file gets the
    /// channels of the `feeds` too: their views, and the log lines and camera snapshots that come
    /// (each written by the next flush).
    pub fn start(
        path: &Path,
        tap: mpsc::Receiver<Arc<Envelope>>,
        feeds: channels::Feeds,
    ) -> Result<Recorder, RecordingError> {
        let channels::Feeds { views, logs, camera } = feeds;
        let format = Format::of(path)?;
        let file = File::create(path).map_err(|source| RecordingError::Create { path: path.to_owned(), source })?;
        let sink: Box<dyn Sink + Send> = match format {
            Format::JsonLines => Box::new(jsonl::JsonLines::new(BufWriter::new(file))),
            Format::Mcap => Box::new(
                mcap::McapSink::new(BufWriter::new(file), channels::Channels::new(views))
                    .map_err(|source| RecordingError::Create { path: path.to_owned(), source })?,
            ),
        };
        let written_to = path.to_owned();
        let writer = std::thread::Builder::new()
            .name("bus-recorder".into())
            .spawn(move || {
                write_all(sink, &tap, logs, camera).map_err(|source| RecordingError::Write { path: written_to, source })
            })
            .map_err(|source| RecordingError::Create { path: path.to_owned(), source })?;
        Ok(Recorder { writer, path: path.to_owned() })
    }

    /// Waits until the tap is closed ([`Bus::close_taps`](crate::Bus::close_taps)) and everything is on disk;
    /// returns the number of envelopes written.
    pub fn finish(self) -> Result<u64, RecordingError> {
        self.writer.join().unwrap_or_else(|_| {
            Err(RecordingError::Write { path: self.path, source: io::Error::other("recorder thread panicked") })
        })
    }
}

#[allow(clippy::disallowed_methods)] // the recorder's own thread, outside the runtime, keeps wall time
fn write_all(
    mut sink: Box<dyn Sink + Send>,
    incoming: &mpsc::Receiver<Arc<Envelope>>,
    mut logs: Option<channels::LogLines>,
    mut camera: Option<channels::Snapshots>,
) -> io::Result<u64> {
    let mut written = 0;
    let mut flushed = std::time::Instant::now();
    // The feeds are drained at every wake, so a burst of snapshots between two flushes stays
    // within their broadcast's capacity.
    let mut drain_feeds = |sink: &mut Box<dyn Sink + Send>| {
        drain(&mut logs, |line| sink.write_log(line))?;
        drain(&mut camera, |snapshot| sink.write_snapshot(snapshot))
    };
    loop {
        let wait = FLUSH_EVERY.saturating_sub(flushed.elapsed());
        match incoming.recv_timeout(wait) {
            Ok(envelope) => {
                sink.write(&envelope)?;
                written += 1;
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        drain_feeds(&mut sink)?;
        if flushed.elapsed() >= FLUSH_EVERY {
            sink.flush()?;
            flushed = std::time::Instant::now();
        }
    }
    drain_feeds(&mut sink)?;
    sink.finish()?;
    Ok(written)
}

/// Writes what has come on `feed` since the last call (a burst beyond the broadcast's capacity
/// loses its oldest items, never delays the bus).
fn drain<T>(
    feed: &mut Option<tokio::sync::broadcast::Receiver<Arc<T>>>,
    mut write: impl FnMut(&T) -> io::Result<()>,
) -> io::Result<()> {
    use tokio::sync::broadcast::error::TryRecvError;
    let Some(receiver) = feed else { return Ok(()) };
    loop {
        match receiver.try_recv() {
            Ok(item) => write(&item)?,
            Err(TryRecvError::Lagged(_)) => continue,
            Err(TryRecvError::Empty) => return Ok(()),
            Err(TryRecvError::Closed) => {
                *feed = None;
                return Ok(());
            }
        }
    }
}

/// Reads a whole recording of either format, rejecting the first record that is not a supported
/// envelope.
pub fn read_recording(path: &Path) -> Result<Vec<Envelope>, RecordingError> {
    let bytes = std::fs::read(path).map_err(|source| RecordingError::Read { path: path.to_owned(), source })?;
    if bytes.starts_with(::mcap::MAGIC) {
        mcap::parse(&bytes, path)
    } else {
        jsonl::parse(BufReader::new(bytes.as_slice()), path)
    }
}

/// An envelope from its JSON, checked as every reader checks it; `Err` says what is wrong.
fn envelope_from(json: &[u8]) -> Result<Envelope, EnvelopeProblem> {
    let envelope: Envelope = serde_json::from_slice(json).map_err(EnvelopeProblem::Malformed)?;
    if envelope.schema != SCHEMA_VERSION {
        return Err(EnvelopeProblem::Version(envelope.schema));
    }
    // A number too large for an `f32` field reads as infinity, which JSON cannot write back (it
    // becomes null): refused, so replay reads only what a recorder could have written.
    let written_back = serde_json::to_vec(&envelope).ok().and_then(|bytes| serde_json::from_slice(&bytes).ok());
    if written_back.as_ref() != Some(&envelope) {
        return Err(EnvelopeProblem::OutOfRange);
    }
    Ok(envelope)
}

#[derive(Debug)]
enum EnvelopeProblem {
    Malformed(serde_json::Error),
    OutOfRange,
    Version(u16),
}
