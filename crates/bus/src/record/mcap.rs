//! The MCAP recording: zstd chunks, the channels of [`Channels`] (one per event kind, the views',
//! the log), each added with its schema when its first message comes.
//!
//! - Log and publish time: the message's time ([`Message::time_ns`]).
//! - MCAP sequence: the envelope's `seq` (truncated to 32 bits, as MCAP's field is).
//! - Replay reads the event channels only; the others are views of the events, and the log.

use std::collections::HashMap;
use std::fs::File;
use std::io::{self, BufWriter};
use std::path::Path;

use super::channels::{CameraSnapshot, ChannelKey, Channels, EVENT_TOPICS, LogLine, Message, topic};
use super::{EnvelopeProblem, RecordingError, Sink, envelope_from};
use crate::envelope::Envelope;

fn to_io(error: ::mcap::McapError) -> io::Error {
    match error {
        ::mcap::McapError::Io(error) => error,
        other => io::Error::other(other),
    }
}

pub(super) struct McapSink {
    writer: ::mcap::Writer<BufWriter<File>>,
    channels: Channels,
    /// Each channel's id, once its first message has come.
    ids: HashMap<ChannelKey, u16>,
}

impl McapSink {
    pub(super) fn new(out: BufWriter<File>, channels: Channels) -> io::Result<McapSink> {
        let writer = ::mcap::WriteOptions::new()
            .profile("")
            .library(concat!("botronka ", env!("CARGO_PKG_VERSION")))
            .compression(Some(::mcap::Compression::Zstd))
            .compression_threads(0)
            .create(out)
            .map_err(to_io)?;
        Ok(McapSink { writer, channels, ids: HashMap::new() })
    }

    /// Writes `message`, adding its channel with its schema first if it is the channel's first.
    fn write_message(&mut self, message: &Message) -> io::Result<()> {
        let channel_id = match self.ids.get(&message.key) {
            Some(&id) => id,
            None => {
                let spec = self.channels.spec(message.key);
                let schema = serde_json::to_vec(&spec.schema)?;
                let schema_id = self.writer.add_schema(&spec.schema_name, "jsonschema", &schema).map_err(to_io)?;
                let id = self
                    .writer
                    .add_channel(schema_id, &spec.topic, "json", &std::collections::BTreeMap::new())
                    .map_err(to_io)?;
                self.ids.insert(message.key, id);
                id
            }
        };
        let header = ::mcap::records::MessageHeader {
            channel_id,
            sequence: message.sequence as u32,
            log_time: message.time_ns,
            publish_time: message.time_ns,
        };
        self.writer.write_to_known_channel(&header, &message.data).map_err(to_io)
    }
}

impl Sink for McapSink {
    fn write(&mut self, envelope: &Envelope) -> io::Result<()> {
        for message in self.channels.messages(envelope, |_| true) {
            self.write_message(&message)?;
        }
        Ok(())
    }

    fn write_log(&mut self, line: &LogLine) -> io::Result<()> {
        self.write_message(&Channels::log_message(line))
    }

    fn write_snapshot(&mut self, snapshot: &CameraSnapshot) -> io::Result<()> {
        self.channels.snapshot_messages(snapshot).iter().try_for_each(|message| self.write_message(message))
    }

    fn flush(&mut self) -> io::Result<()> {
        self.writer.flush().map_err(to_io)
    }

    fn finish(mut self: Box<Self>) -> io::Result<()> {
        self.writer.finish().map_err(to_io)?;
        let out = self.writer.into_inner();
        out.get_ref().sync_data()
    }
}

/// The longest record (a chunk, uncompressed, or a message) a reader takes: far more than the
/// recorder writes in a flush, far less than a forged length could make a reader allocate.
pub const MAX_RECORD_BYTES: usize = 64 << 20;

/// An MCAP recording's envelopes, in the order they were written; `path` names it in errors.
///
/// It reads with the mcap crate's sans-io reader, every record's length limited and each chunk's
/// CRC checked before its messages are taken: the crate's `MessageStream` sets no limit and
/// allocates whatever a record inside a chunk says it holds (8.5 EB, found by fuzzing).
pub fn parse(bytes: &[u8], path: &Path) -> Result<Vec<Envelope>, RecordingError> {
    use ::mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let unreadable = |source| RecordingError::Mcap { path: path.to_owned(), source };
    let options =
        LinearReaderOptions::default().with_record_length_limit(MAX_RECORD_BYTES).with_prevalidate_chunk_crcs(true);
    let mut reader = LinearReader::new_with_options(options);
    let mut rest = bytes;
    let mut topics: HashMap<u16, String> = HashMap::new();
    let mut envelopes = Vec::new();
    let mut index = 0;
    while let Some(event) = reader.next_event() {
        let record = match event.map_err(unreadable)? {
            LinearReadEvent::ReadRequest(need) => {
                let length = need.min(rest.len());
                reader.insert(length).copy_from_slice(&rest[..length]);
                reader.notify_read(length);
                rest = &rest[length..];
                continue;
            }
            LinearReadEvent::Record { data, opcode } => ::mcap::parse_record(opcode, data).map_err(unreadable)?,
        };
        match record {
            ::mcap::records::Record::Channel(channel) => {
                topics.insert(channel.id, channel.topic);
            }
            ::mcap::records::Record::Message { header, data } => {
                index += 1;
                let topic = topics.get(&header.channel_id).cloned();
                let problem = |problem: String| RecordingError::MalformedMessage {
                    path: path.to_owned(),
                    index,
                    topic: topic.clone().unwrap_or_else(|| format!("channel {}", header.channel_id)),
                    problem,
                };
                let Some(topic) = topic.as_deref() else {
                    return Err(problem("a channel that was never announced".into()));
                };
                // The other channels (the range as numbers, the display) are views of the events.
                if !topic.starts_with(EVENT_TOPICS) {
                    continue;
                }
                let envelope = envelope_from(&data).map_err(|error| {
                    problem(match error {
                        EnvelopeProblem::Malformed(error) => format!("expected a bus envelope as JSON: {error}"),
                        EnvelopeProblem::OutOfRange => {
                            "a number is too large for its field: expected a finite value".into()
                        }
                        EnvelopeProblem::Version(found) => format!(
                            "schema version {found} is not supported (expected {})",
                            crate::envelope::SCHEMA_VERSION
                        ),
                    })
                })?;
                if topic != self::topic(envelope.event.type_name()) {
                    return Err(problem(format!("a {} event on the wrong channel", envelope.event.type_name())));
                }
                envelopes.push(envelope);
            }
            _ => {}
        }
    }
    Ok(envelopes)
}
