//! The JSON-lines recording: one envelope per line.

use std::fs::File;
use std::io::{self, BufRead, BufWriter, Write};
use std::path::Path;

use super::{EnvelopeProblem, RecordingError, Sink, envelope_from};
use crate::envelope::Envelope;

pub(super) struct JsonLines {
    out: BufWriter<File>,
}

impl JsonLines {
    pub(super) fn new(out: BufWriter<File>) -> JsonLines {
        JsonLines { out }
    }
}

impl Sink for JsonLines {
    fn write(&mut self, envelope: &Envelope) -> io::Result<()> {
        serde_json::to_writer(&mut self.out, envelope)?;
        self.out.write_all(b"\n")
    }

    fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    fn finish(mut self: Box<Self>) -> io::Result<()> {
        self.out.flush()?;
        self.out.get_ref().sync_data()
    }
}

/// A JSON-lines recording from any reader; `path` names it in errors.
pub fn parse(mut source: impl BufRead, path: &Path) -> Result<Vec<Envelope>, RecordingError> {
    let mut envelopes = Vec::new();
    let mut line = Vec::new();
    for line_no in 1.. {
        line.clear();
        let read = source.read_until(b'\n', &mut line);
        if read.map_err(|source| RecordingError::Read { path: path.to_owned(), source })? == 0 {
            break;
        }
        if line.trim_ascii().is_empty() {
            continue;
        }
        // Bytes, not text: a line that is not UTF-8 is a malformed envelope at its line.
        let envelope = envelope_from(&line).map_err(|problem| {
            let path = path.to_owned();
            match problem {
                EnvelopeProblem::Malformed(source) => RecordingError::Malformed { path, line: line_no, source },
                EnvelopeProblem::OutOfRange => RecordingError::OutOfRange { path, line: line_no },
                EnvelopeProblem::Version(found) => RecordingError::Version { path, line: line_no, found },
            }
        })?;
        envelopes.push(envelope);
    }
    Ok(envelopes)
}
