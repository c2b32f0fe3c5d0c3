//! Logging: `tracing` to stderr (human or JSON) or to journald under systemd. Stdout is for command output.
//! The same lines, as far as the filter lets them through, go to whoever asks for [`lines`]: an
//! MCAP recording and the live Foxglove view show them as `foxglove.Log`.

use std::fmt::Write as _;
use std::sync::{Arc, LazyLock};

use botronka_bus::record::channels::{LogLevel, LogLine, LogLines};
use tokio::sync::broadcast;
use tracing_subscriber::EnvFilter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

use crate::settings::LogFormat;

/// Installs the global subscriber. `RUST_LOG` wins over `filter`.
pub fn init(format: LogFormat, filter: &str) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(filter));
    let format = match format {
        // systemd sets JOURNAL_STREAM for services whose stderr goes to the journal.
        LogFormat::Auto if std::env::var_os("JOURNAL_STREAM").is_some() => LogFormat::Journald,
        LogFormat::Auto => LogFormat::Human,
        other => other,
    };
    let registry = tracing_subscriber::registry().with(filter).with(Broadcast);
    let installed = match format {
        LogFormat::Journald => match tracing_journald::layer() {
            Ok(journald) => registry.with(journald).try_init(),
            Err(error) => {
                let installed = registry.with(human()).try_init();
                tracing::warn!(%error, "journald is not reachable; logging to stderr");
                installed
            }
        },
        LogFormat::Json => {
            registry.with(tracing_subscriber::fmt::layer().json().with_writer(std::io::stderr)).try_init()
        }
        LogFormat::Human | LogFormat::Auto => registry.with(human()).try_init(),
    };
    // A subscriber already installed (tests calling into the CLI twice) keeps logging; nothing to do.
    drop(installed);
}

fn human<S>() -> impl tracing_subscriber::Layer<S>
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
{
    tracing_subscriber::fmt::layer().with_writer(std::io::stderr).with_target(false)
}

/// How many log lines wait for a slow reader before the oldest are lost.
const LINES_KEPT: usize = 1024;

static LINES: LazyLock<broadcast::Sender<Arc<LogLine>>> = LazyLock::new(|| broadcast::channel(LINES_KEPT).0);

/// The log lines from now on (nothing, unless [`init`] installed the logger).
pub fn lines() -> LogLines {
    LINES.subscribe()
}

/// Sends every line that passes the filter to [`LINES`], when someone listens.
struct Broadcast;

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for Broadcast {
    fn on_event(&self, event: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) {
        if LINES.receiver_count() == 0 {
            return;
        }
        let metadata = event.metadata();
        let mut text = Text::default();
        event.record(&mut text);
        let level = match *metadata.level() {
            tracing::Level::ERROR => LogLevel::Error,
            tracing::Level::WARN => LogLevel::Warning,
            tracing::Level::INFO => LogLevel::Info,
            tracing::Level::DEBUG | tracing::Level::TRACE => LogLevel::Debug,
        };
        let time_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |since| u64::try_from(since.as_nanos()).unwrap_or(u64::MAX));
        // Nobody listening any more is not an error: the line is simply not kept.
        drop(LINES.send(Arc::new(LogLine {
            time_ns,
            level,
            target: metadata.target().to_owned(),
            message: text.into_line(),
            file: metadata.file().map(str::to_owned),
            line: metadata.line(),
        })));
    }
}

/// A line's message followed by its fields as `name=value`, as the human format writes them.
#[derive(Default)]
struct Text {
    message: String,
    fields: String,
}

impl Text {
    fn record(&mut self, field: &tracing::field::Field, value: std::fmt::Arguments<'_>) {
        if field.name() == "message" {
            let _ = self.message.write_fmt(value);
        } else {
            let _ = write!(self.fields, " {}={value}", field.name());
        }
    }

    fn into_line(self) -> String {
        (self.message + &self.fields).trim_start().to_owned()
    }
}

impl tracing::field::Visit for Text {
    fn record_str(&mut self, field: &tracing::field::Field, value: &str) {
        self.record(field, format_args!("{value}"));
    }

    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        self.record(field, format_args!("{value:?}"));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_reaches_its_listeners_with_level_target_message_and_fields() {
        let mut lines = lines();
        let subscriber = tracing_subscriber::registry().with(Broadcast);
        tracing::subscriber::with_default(subscriber, || {
            tracing::warn!(target: "world", child = "motion", cm = 17.5, "obstacle ahead");
        });
        let line = lines.try_recv().expect("a line");
        assert_eq!((line.level, line.target.as_str()), (LogLevel::Warning, "world"));
        assert_eq!(line.message, "obstacle ahead child=motion cm=17.5");
        assert!(line.file.as_deref().is_some_and(|file| file.ends_with("logging.rs")) && line.line.is_some());
        assert!(line.time_ns > 1_700_000_000_000_000_000, "{}", line.time_ns);
    }
}
