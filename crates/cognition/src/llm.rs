//! The LLM: llama.cpp's `llama-server` through its OpenAI-compatible chat API.
//!
//! The decision schema is generated from [`LlmDecision`] and sent as `response_format` `json_schema`
//! (with `maxLength` on strings), so the server constrains the model to it. The reply is still parsed
//! defensively: prose around the object, wrong types, empty fields and truncation are handled, and
//! anything unusable is an [`LlmFailure`], never speech with braces in it and never an action.

use std::future::Future;
use std::pin::Pin;
use std::time::Duration;

use backon::{ExponentialBuilder, Retryable};
use botronka_bus::motion::Grammar;
use botronka_bus::{Command, Decision, DecisionKind, Trust};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// The decision the model must give, defined as a type rather than described in the prompt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
/// Replies are read into it; the schema sent to the server is `DecisionShape`'s.
pub struct LlmDecision {
    /// "chat" for conversation, "command" for a movement request.
    #[serde(rename = "type")]
    pub kind: LlmKind,
    /// A concise movement instruction, or null.
    #[schemars(length(max = 80))]
    pub command: Option<String>,
    /// What to say, short and natural.
    #[schemars(length(min = 1, max = 200))]
    pub speak: String,
    /// The trust the request needs, 0 (anyone) to 3 (owner).
    #[schemars(range(min = 0, max = 3))]
    pub requires_trust: u8,
}

/// The `type` of an LLM decision, `"chat"` or `"command"` on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum LlmKind {
    /// Conversation: speech only; any `command` it carries is dropped.
    Chat,
    /// A request to act: `command` holds the instruction, parsed by the motion grammar.
    Command,
}

impl LlmDecision {
    /// The robot's decision: the command text parsed once, here, into a typed [`Command`]; the
    /// trust level named. A chat reply never carries a command.
    pub fn decision(&self, grammar: &Grammar) -> Decision {
        let (kind, command) = match (self.kind, self.command.as_deref()) {
            (LlmKind::Command, Some(command)) => (DecisionKind::Command, Some(Command::parse(command, grammar))),
            (LlmKind::Command, None) => (DecisionKind::Command, None),
            (LlmKind::Chat, _) => (DecisionKind::Chat, None),
        };
        let requires_trust = Trust::from_level(self.requires_trust.min(Trust::Owner.level())).unwrap_or(Trust::Owner);
        Decision { kind, speak: self.speak.clone(), command, requires_trust }
    }
}

/// The shape the grammar enforces: a command has a command, a chat has none. Generated into the
/// `anyOf` of the schema sent to llama-server, so a small model cannot answer "chat" with a command
/// or "command" without one.
///
/// Field order matters: llama-server builds its grammar in this order. With `requires_trust`
/// first, Gemma 3 270M rates the request before it names its type, and routes motion requests to
/// commands (5 of 5 here, against 2 of 5 with the type first).
#[derive(JsonSchema)]
#[serde(untagged)]
#[allow(dead_code)] // only its schema is used; replies are read into `LlmDecision`
enum DecisionShape {
    Command(CommandShape),
    Chat(ChatShape),
}

#[derive(JsonSchema)]
#[allow(dead_code)]
struct CommandShape {
    /// The trust the request needs, 0 (anyone) to 3 (owner).
    #[schemars(range(min = 0, max = 3))]
    requires_trust: u8,
    #[serde(rename = "type")]
    kind: CommandTag,
    /// A concise movement instruction.
    #[schemars(length(min = 1, max = 80))]
    command: String,
    /// What to say, short and natural.
    #[schemars(length(min = 1, max = 200))]
    speak: String,
}

#[derive(JsonSchema)]
#[allow(dead_code)]
struct ChatShape {
    /// The trust the request needs, 0 (anyone) to 3 (owner).
    #[schemars(range(min = 0, max = 3))]
    requires_trust: u8,
    #[serde(rename = "type")]
    kind: ChatTag,
    /// Always null for chat.
    command: (),
    /// What to say, short and natural.
    #[schemars(length(min = 1, max = 200))]
    speak: String,
}

#[derive(JsonSchema)]
#[serde(rename_all = "lowercase")]
#[allow(dead_code)]
enum CommandTag {
    Command,
}

#[derive(JsonSchema)]
#[serde(rename_all = "lowercase")]
#[allow(dead_code)]
enum ChatTag {
    Chat,
}

/// The JSON schema sent to llama-server: [`LlmDecision`] with the command tied to the type.
pub fn decision_schema() -> Value {
    // Inlined, so the grammar converter sees one self-contained object per shape.
    let generator = schemars::generate::SchemaSettings::draft2020_12()
        .with(|settings| settings.inline_subschemas = true)
        .into_generator();
    serde_json::to_value(generator.into_root_schema_for::<DecisionShape>()).unwrap_or(Value::Null)
}

/// Why the LLM gave no usable decision.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LlmFailure {
    /// No connection could be made (or the spawned server exited); the only failure retried.
    #[error("llama-server is not reachable at {url}: {reason}")]
    Unreachable {
        /// The address tried.
        url: String,
        /// The transport's error, or how the process exited.
        reason: String,
    },
    /// The client timed out (the request timeout), or the server was not ready within the startup timeout.
    #[error("llama-server did not answer within {0:?}")]
    Timeout(Duration),
    /// The server answered with a status other than success.
    #[error("llama-server answered HTTP {status}: {body}")]
    Http {
        /// The HTTP status code.
        status: u16,
        /// The response body's first 120 characters.
        body: String,
    },
    /// Generation stopped at `max_tokens` (`finish_reason` `"length"`).
    #[error("the reply was cut off at max_tokens")]
    Truncated,
    /// The body or the model's message held no usable decision; the text says what was wrong.
    #[error("the reply is not a decision: {0}")]
    Malformed(String),
    /// The response outgrew [`MAX_REPLY_BYTES`] (whole) or [`MAX_STREAM_BYTES`] (streamed).
    #[error("llama-server sent more than {limit} bytes; a decision is far smaller")]
    TooLarge {
        /// The limit it passed, in bytes.
        limit: usize,
    },
}

/// The most a whole (unstreamed) reply may hold: a decision is a few hundred bytes.
pub const MAX_REPLY_BYTES: usize = 64 * 1024;
/// The most a streamed reply may hold: each token comes wrapped in an event of a few hundred bytes.
pub const MAX_STREAM_BYTES: usize = 1024 * 1024;

/// Said when the model gives no speech (the Python prototype's words, kept).
const EMPTY_SPEECH: &str = "I heard you.";

/// Reads the model's message; raw JSON is never spoken. Wrong types where the
/// robot could act (a command that is not text) are failures; other fields fall back to safe values.
pub fn parse_reply(content: &str, finish_reason: Option<&str>) -> Result<LlmDecision, LlmFailure> {
    if finish_reason == Some("length") {
        return Err(LlmFailure::Truncated);
    }
    let object =
        first_object(content).ok_or_else(|| LlmFailure::Malformed(format!("no JSON object in {:?}", clip(content))))?;
    let DistinctFields(fields) = serde_json::from_str(object)
        .map_err(|error| LlmFailure::Malformed(format!("{error} in {:?}", clip(object))))?;
    let text = |key: &str| fields.get(key).and_then(Value::as_str).map(str::trim).unwrap_or_default().to_owned();
    let kind = if text("type").eq_ignore_ascii_case("command") { LlmKind::Command } else { LlmKind::Chat };
    let speak = Some(text("speak")).filter(|speak| !speak.is_empty()).unwrap_or_else(|| EMPTY_SPEECH.to_owned());
    let command = match fields.get("command") {
        Some(Value::String(command)) => Some(command.trim().to_owned()).filter(|command| !command.is_empty()),
        Some(Value::Null) | None => None,
        Some(other) => {
            return Err(LlmFailure::Malformed(format!(
                "command is {}: expected a string or null",
                clip(&other.to_string())
            )));
        }
    };
    let requires_trust = match fields.get("requires_trust") {
        Some(Value::Number(number)) => number.as_f64().map_or(0, |level| level.clamp(0.0, 3.0) as u8),
        Some(Value::String(level)) => level.trim().parse::<f64>().map_or(0, |level| level.clamp(0.0, 3.0) as u8),
        _ => 0,
    };
    // A chat reply never carries a command: only a command reply can make the robot act.
    let command = if kind == LlmKind::Chat { None } else { command };
    Ok(LlmDecision { kind, command, speak, requires_trust })
}

/// A JSON object whose keys are distinct. A repeated key is ambiguous (JSON readers keep either
/// one), and a stream may already have said the first one's speech.
struct DistinctFields(serde_json::Map<String, Value>);

impl<'de> Deserialize<'de> for DistinctFields {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<DistinctFields, D::Error> {
        struct Fields;
        impl<'de> serde::de::Visitor<'de> for Fields {
            type Value = DistinctFields;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a JSON object with distinct keys")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<DistinctFields, A::Error> {
                let mut fields = serde_json::Map::new();
                while let Some((key, value)) = map.next_entry::<String, Value>()? {
                    if fields.contains_key(&key) {
                        return Err(serde::de::Error::custom(format!("the key {key:?} appears twice")));
                    }
                    fields.insert(key, value);
                }
                Ok(DistinctFields(fields))
            }
        }
        deserializer.deserialize_map(Fields)
    }
}

fn clip(text: &str) -> String {
    text.chars().take(120).collect()
}

/// The first balanced `{…}` in `text`, ignoring braces inside JSON strings.
fn first_object(text: &str) -> Option<&str> {
    let start = text.find('{')?;
    let (mut depth, mut in_string, mut escaped) = (0usize, false, false);
    for (offset, c) in text[start..].char_indices() {
        match (in_string, escaped, c) {
            (true, true, _) => escaped = false,
            (true, false, '\\') => escaped = true,
            (true, false, '"') => in_string = false,
            (true, false, _) => {}
            (false, _, '"') => in_string = true,
            (false, _, '{') => depth += 1,
            (false, _, '}') => {
                depth -= 1;
                if depth == 0 {
                    return Some(&text[start..=start + offset]);
                }
            }
            _ => {}
        }
    }
    None
}

/// The speech of a chat decision still being generated, as far as it goes (unescaped, leading
/// whitespace trimmed); `None` until the decision is known to be a chat and its `speak` has begun.
/// A command's words are never spoken before the whole decision is judged. Only the first
/// object's own fields count, as [`parse_reply`] reads them: not prose before it, not a nested
/// object, and nothing once a key repeats (the reply will be refused).
pub fn speech_so_far(content: &str) -> Option<String> {
    let fields = top_level_strings(content);
    let field = |name: &str| {
        let mut named = fields.iter().filter(|field| field.key == name);
        match (named.next(), named.next()) {
            (Some(field), None) => Some(field),
            _ => None,
        }
    };
    let kind = field("type")?;
    if !kind.closed || !kind.value.eq_ignore_ascii_case("chat") {
        return None;
    }
    let distinct = fields.iter().enumerate().all(|(at, field)| fields[..at].iter().all(|seen| seen.key != field.key));
    distinct.then(|| field("speak").map(|speak| speak.value.trim_start().to_owned())).flatten()
}

/// A string field of an object still being generated.
#[derive(Debug, PartialEq)]
struct PartialField {
    key: String,
    /// Unescaped as far as it goes.
    value: String,
    closed: bool,
}

/// The fields of the first `{…}` in `content` whose values are strings, as far as they go; keys
/// with other values are listed with an empty value, so repeats show.
fn top_level_strings(content: &str) -> Vec<PartialField> {
    let mut fields = Vec::new();
    let Some(start) = content.find('{') else { return fields };
    let mut rest = &content[start + 1..];
    // A string just read at the top level (a key if a colon follows), and the key awaiting its value.
    let (mut depth, mut string, mut key) = (1usize, None, None::<String>);
    while let Some(c) = rest.chars().next() {
        if c == '"' {
            let (value, closed, used) = read_string(&rest[1..]);
            rest = &rest[1 + used..];
            if depth == 1 {
                match key.take() {
                    Some(key) => fields.push(PartialField { key, value, closed }),
                    None => string = Some(value),
                }
            }
            if !closed {
                break;
            }
            continue;
        }
        match c {
            ':' if depth == 1 => {
                key = string.take();
                if let Some(key) = &key {
                    let value_is_string = rest[1..].trim_start().starts_with('"');
                    if !value_is_string {
                        fields.push(PartialField { key: key.clone(), value: String::new(), closed: true });
                    }
                }
            }
            ',' if depth == 1 => (string, key) = (None, None),
            '{' | '[' => depth += 1,
            '}' | ']' => {
                depth -= 1;
                if depth == 0 {
                    break;
                }
            }
            _ => {}
        }
        rest = &rest[c.len_utf8()..];
    }
    fields
}

/// A JSON string's text after its opening quote, unescaped as far as it goes: the text, whether
/// it is closed, and the bytes used (the closing quote included).
fn read_string(after_quote: &str) -> (String, bool, usize) {
    let mut value = String::new();
    let mut chars = after_quote.char_indices();
    while let Some((at, c)) = chars.next() {
        match c {
            '"' => return (value, true, at + 1),
            '\\' => match chars.next().map(|(_, c)| c) {
                Some('n') => value.push('\n'),
                Some('r') => value.push('\r'),
                Some('t') => value.push('\t'),
                Some('b') => value.push('\u{8}'),
                Some('f') => value.push('\u{c}'),
                Some('u') => {
                    let hex: String = chars.by_ref().take(4).map(|(_, c)| c).collect();
                    match u32::from_str_radix(&hex, 16).ok().and_then(char::from_u32) {
                        Some(c) if hex.len() == 4 => value.push(c),
                        _ => return (value, false, after_quote.len()),
                    }
                }
                Some(other) => value.push(other),
                None => return (value, false, after_quote.len()),
            },
            c => value.push(c),
        }
    }
    (value, false, after_quote.len())
}

/// The end of the last whole sentence in `speech` (after its `.`, `!` or `?` and the space that
/// shows more follows), or 0.
pub fn whole_sentences(speech: &str) -> usize {
    let bytes = speech.as_bytes();
    (1..bytes.len())
        .rev()
        .find(|&at| matches!(bytes[at - 1], b'.' | b'!' | b'?') && bytes[at].is_ascii_whitespace())
        .map_or(0, |at| at + 1)
}

/// A completion from a whole (not streamed) response body.
fn completion_of(text: &str) -> Result<Completion, LlmFailure> {
    let reply: Value =
        serde_json::from_str(text).map_err(|error| LlmFailure::Malformed(format!("response body: {error}")))?;
    let choice =
        reply["choices"].get(0).ok_or_else(|| LlmFailure::Malformed(format!("no choices in {:?}", clip(text))))?;
    Ok(Completion {
        content: choice["message"]["content"].as_str().unwrap_or_default().to_owned(),
        finish_reason: choice["finish_reason"].as_str().map(str::to_owned),
        timings: reply["timings"].clone(),
    })
}

/// Where a streamed reply's sentences go as soon as each is whole.
pub type Sentences = tokio::sync::mpsc::UnboundedSender<String>;

/// An example exchange sent before the user's turn.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Example {
    /// What the user says in the example.
    pub user: String,
    /// The decision as JSON text.
    pub reply: String,
}

/// What the agent asks the LLM.
#[derive(Clone, Debug, PartialEq)]
pub struct LlmRequest {
    /// The person's words, trimmed; sent as the last user message.
    pub utterance: String,
    /// Earlier turns with the same person, oldest first, as (user, robot) lines.
    pub history: Vec<(String, String)>,
}

/// Something that turns an utterance into a decision: llama-server, or a fake in tests. A chat
/// reply's sentences go to `sentences` as they are generated (each exactly as it starts the
/// decision's `speak`); the decision itself comes whole at the end.
pub trait Llm: Send + Sync {
    /// The decision on `request`; a chat reply's whole sentences go to `sentences` meanwhile.
    fn decide<'a>(
        &'a self,
        request: &'a LlmRequest,
        sentences: &'a Sentences,
    ) -> Pin<Box<dyn Future<Output = Result<LlmDecision, LlmFailure>> + Send + 'a>>;
}

/// The settings the client needs (from `[cognition.llm]`).
#[derive(Clone, Debug, PartialEq)]
pub struct LlmSettings {
    /// Base URL of llama-server's OpenAI-compatible API; `/health` and `/v1/chat/completions` are appended.
    pub url: String,
    /// Sent as every request's `model`.
    pub model: String,
    /// The first message of every request.
    pub system_prompt: String,
    /// Few-shot exchanges sent after the system prompt; empty when `few_shot` is off.
    pub examples: Vec<Example>,
    /// Sampling temperature, 0 to 2.
    pub temperature: f64,
    /// Most tokens generated per reply; a reply cut off there is [`LlmFailure::Truncated`].
    pub max_tokens: u32,
    /// Sampling seed, so the same question gets the same answer.
    pub seed: i64,
    /// Longest wait to connect.
    pub connect_timeout: Duration,
    /// Longest one request may take, the whole body included; past it, [`LlmFailure::Timeout`].
    pub request_timeout: Duration,
    /// Retries when the server cannot be reached (never for slow or bad answers).
    pub retries: u32,
    /// Streamed completions (`stream: true`), said sentence by sentence.
    pub stream: bool,
}

/// A completion as llama-server sent it.
#[derive(Clone, Debug, PartialEq)]
pub struct Completion {
    /// The model's message text (the deltas joined, when streamed).
    pub content: String,
    /// Why generation stopped (`"stop"`, `"length"`, …), if the server said.
    pub finish_reason: Option<String>,
    /// llama-server's own timings (`prompt_ms`, `predicted_ms`, `predicted_per_second`, …), if sent.
    pub timings: Value,
}

/// A persistent HTTP client for llama-server.
#[derive(Debug)]
pub struct LlamaServer {
    http: reqwest::Client,
    settings: LlmSettings,
    schema: Value,
}

impl LlamaServer {
    /// A client with `settings`' timeouts and the decision schema; fails only when the HTTP client
    /// cannot be built.
    pub fn new(settings: LlmSettings) -> Result<LlamaServer, LlmFailure> {
        let http = reqwest::Client::builder()
            .connect_timeout(settings.connect_timeout)
            .timeout(settings.request_timeout)
            .build()
            .map_err(|error| LlmFailure::Unreachable { url: settings.url.clone(), reason: error.to_string() })?;
        Ok(LlamaServer { http, settings, schema: decision_schema() })
    }

    fn endpoint(&self, path: &str) -> String {
        format!("{}{path}", self.settings.url.trim_end_matches('/'))
    }

    /// Ready means the model is loaded (`/health` answers 200), not merely that the port is open.
    pub async fn ready(&self) -> bool {
        match self.http.get(self.endpoint("/health")).send().await {
            Ok(response) => response.status().is_success(),
            Err(_) => false,
        }
    }

    /// The request body: system prompt, examples, history, the user's turn, and the schema.
    pub fn body(&self, request: &LlmRequest) -> Value {
        let mut messages = vec![json!({ "role": "system", "content": self.settings.system_prompt })];
        for example in &self.settings.examples {
            messages.push(json!({ "role": "user", "content": example.user }));
            messages.push(json!({ "role": "assistant", "content": example.reply }));
        }
        for (user, robot) in &request.history {
            messages.push(json!({ "role": "user", "content": user }));
            messages.push(json!({ "role": "assistant", "content": robot }));
        }
        messages.push(json!({ "role": "user", "content": request.utterance }));
        json!({
            "model": self.settings.model,
            "messages": messages,
            "temperature": self.settings.temperature,
            "max_tokens": self.settings.max_tokens,
            "seed": self.settings.seed,
            "response_format": { "type": "json_schema", "json_schema": { "name": "decision", "schema": self.schema } },
        })
    }

    /// Fills the server's prompt cache with what every request begins with (the system prompt and
    /// the examples), so the first question after start-up does not wait for them: one request
    /// that generates a single token.
    pub async fn warm_up(&self) -> Result<(), LlmFailure> {
        let mut body = self.body(&LlmRequest { utterance: "hello".into(), history: Vec::new() });
        body["max_tokens"] = json!(1);
        self.post(&body).await.map(|_| ())
    }

    /// One completion as the server sent it, before parsing into a decision.
    pub async fn complete(&self, request: &LlmRequest) -> Result<Completion, LlmFailure> {
        self.post(&self.body(request)).await
    }

    async fn post(&self, body: &Value) -> Result<Completion, LlmFailure> {
        let url = self.endpoint("/v1/chat/completions");
        let mut response =
            self.http.post(&url).json(body).send().await.map_err(|error| self.transport(&url, &error))?;
        let status = response.status();
        let body = self.read_whole(&url, &mut response).await?;
        let text = String::from_utf8_lossy(&body);
        if !status.is_success() {
            return Err(LlmFailure::Http { status: status.as_u16(), body: clip(&text) });
        }
        completion_of(&text)
    }

    /// A whole reply's body, refused past [`MAX_REPLY_BYTES`] (the client's timeout covers it all).
    async fn read_whole(&self, url: &str, response: &mut reqwest::Response) -> Result<Vec<u8>, LlmFailure> {
        let mut body = Vec::new();
        while let Some(chunk) = response.chunk().await.map_err(|error| self.transport(url, &error))? {
            if body.len() + chunk.len() > MAX_REPLY_BYTES {
                return Err(LlmFailure::TooLarge { limit: MAX_REPLY_BYTES });
            }
            body.extend_from_slice(&chunk);
        }
        Ok(body)
    }

    /// The completion streamed (`stream: true`, server-sent events): a chat reply's whole
    /// sentences go to `sentences` while the rest is generated.
    async fn post_streaming(&self, body: &Value, sentences: &Sentences) -> Result<Completion, LlmFailure> {
        let url = self.endpoint("/v1/chat/completions");
        let mut body = body.clone();
        body["stream"] = Value::Bool(true);
        let mut response =
            self.http.post(&url).json(&body).send().await.map_err(|error| self.transport(&url, &error))?;
        let status = response.status();
        if !status.is_success() {
            let text = self.read_whole(&url, &mut response).await.unwrap_or_default();
            return Err(LlmFailure::Http { status: status.as_u16(), body: clip(&String::from_utf8_lossy(&text)) });
        }
        // `body[read..searched]` holds no newline: each byte is looked at once, however long a
        // line grows (a line without end used to be scanned again for every chunk).
        let (mut body, mut read, mut searched, mut events) = (Vec::new(), 0, 0, 0);
        let (mut content, mut finish_reason, mut timings) = (String::new(), None, Value::Null);
        let mut said = 0;
        // A stream that breaks off is what it said so far: the reply is judged on that.
        'stream: loop {
            let chunk = match response.chunk().await {
                Ok(Some(chunk)) => chunk,
                Ok(None) => break,
                Err(error) => {
                    tracing::warn!(%error, "the LLM's stream broke off");
                    break;
                }
            };
            if body.len() + chunk.len() > MAX_STREAM_BYTES {
                return Err(LlmFailure::TooLarge { limit: MAX_STREAM_BYTES });
            }
            body.extend_from_slice(&chunk);
            while let Some(at) = body[searched..].iter().position(|&b| b == b'\n') {
                let end = searched + at;
                let line = String::from_utf8_lossy(&body[read..end]).into_owned();
                (read, searched) = (end + 1, end + 1);
                let Some(data) = line.trim().strip_prefix("data:").map(str::trim) else { continue };
                events += 1;
                if data == "[DONE]" {
                    break 'stream;
                }
                let event: Value = serde_json::from_str(data)
                    .map_err(|error| LlmFailure::Malformed(format!("stream event {:?}: {error}", clip(data))))?;
                let choice = &event["choices"][0];
                content.push_str(choice["delta"]["content"].as_str().unwrap_or_default());
                if let Some(reason) = choice["finish_reason"].as_str() {
                    finish_reason = Some(reason.to_owned());
                }
                if !event["timings"].is_null() {
                    timings = event["timings"].clone();
                }
                if let Some(speech) = speech_so_far(&content) {
                    let whole = whole_sentences(&speech);
                    if whole > said {
                        let _ = sentences.send(speech[said..whole].to_owned());
                        said = whole;
                    }
                }
            }
            searched = body.len();
        }
        if events == 0 {
            // Not a stream at all: a server that ignores `stream` sends the whole completion.
            return completion_of(&String::from_utf8_lossy(&body));
        }
        Ok(Completion { content, finish_reason, timings })
    }

    /// A connection never made (refused, or not accepted within `connect_timeout`) is
    /// [`LlmFailure::Unreachable`], and retried; a request that ran out of time once connected is
    /// [`LlmFailure::Timeout`].
    fn transport(&self, url: &str, error: &reqwest::Error) -> LlmFailure {
        if error.is_timeout() && !error.is_connect() {
            LlmFailure::Timeout(self.settings.request_timeout)
        } else {
            LlmFailure::Unreachable { url: url.to_owned(), reason: error.to_string() }
        }
    }
}

impl Llm for LlamaServer {
    fn decide<'a>(
        &'a self,
        request: &'a LlmRequest,
        sentences: &'a Sentences,
    ) -> Pin<Box<dyn Future<Output = Result<LlmDecision, LlmFailure>> + Send + 'a>> {
        Box::pin(async move {
            let body = self.body(request);
            // Only a connection that could not be made is retried: a slow or wrong answer would only be slower again.
            let completion = (|| async {
                if self.settings.stream { self.post_streaming(&body, sentences).await } else { self.post(&body).await }
            })
            .retry(
                ExponentialBuilder::default()
                    .with_min_delay(Duration::from_millis(200))
                    .with_max_times(self.settings.retries as usize),
            )
            .when(|failure| matches!(failure, LlmFailure::Unreachable { .. }))
            .await?;
            parse_reply(&completion.content, completion.finish_reason.as_deref())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn parsed(content: &str) -> Decision {
        parse_reply(content, Some("stop")).expect("a decision").decision(&Grammar::default())
    }

    #[test]
    fn a_command_reply_is_parsed_once_into_a_plan() {
        let decision =
            parsed(r#"{"type":"command","speak":"On it!","command":"move forward 10cm","requires_trust":2}"#);
        assert_eq!(decision.kind, DecisionKind::Command);
        let expected = botronka_bus::motion::parse_motion("move forward 10cm", &Grammar::default());
        assert_eq!(decision.command.and_then(|command| command.plan().copied()), expected);
        assert_eq!(decision.requires_trust, Trust::Friend);
        let half =
            parsed(r#"{"type":"command","speak":"Ok","command":"turn left for 1.5 seconds","requires_trust":0}"#);
        assert_eq!(half.command.and_then(|command| command.plan().and_then(|plan| plan.duration_s)), Some(1.5));
        let beep = parsed(r#"{"type":"command","speak":"Beep!","command":"beep","requires_trust":0}"#);
        assert_eq!(beep.command, Some(Command::Beep));
    }

    /// A command that is not text is not a decision: `["move","forward"]` once drove for 5 s.
    #[test]
    fn a_command_of_the_wrong_type_is_a_failure_never_an_action() {
        for command in [r#"["move","forward"]"#, r#"{"action":"forward"}"#, "5", "true"] {
            let content = format!(r#"{{"type":"command","speak":"Ok","command":{command},"requires_trust":0}}"#);
            assert!(matches!(parse_reply(&content, None), Err(LlmFailure::Malformed(_))), "{command}");
        }
    }

    #[test]
    fn prose_and_fences_around_the_object_are_ignored() {
        let decision =
            parsed("Sure! ```json\n{\"type\": \"chat\", \"speak\": \"Hi {there}\", \"command\": null}\n``` bye");
        assert_eq!((decision.kind, decision.speak.as_str()), (DecisionKind::Chat, "Hi {there}"));
    }

    #[test]
    fn the_originals_normalisations() {
        let decision = parsed(r#"{"type":"DANCE","speak":"  ","command":"  ","requires_trust":"9"}"#);
        assert_eq!(
            decision,
            Decision {
                kind: DecisionKind::Chat,
                speak: "I heard you.".into(),
                command: None,
                requires_trust: Trust::Owner
            }
        );
        let chat = parsed(r#"{"type":"chat","speak":"ok","command":"move forward","requires_trust":-4}"#);
        assert_eq!((chat.command, chat.requires_trust), (None, Trust::Unknown), "a chat reply never carries a command");
    }

    #[test]
    fn malformed_or_truncated_replies_are_failures_never_speech() {
        assert_eq!(
            parse_reply(r#"{"type": "chat", "speak":"#, None).map_err(|e| matches!(e, LlmFailure::Malformed(_))),
            Err(true)
        );
        assert!(matches!(parse_reply("I think you should move.", None), Err(LlmFailure::Malformed(_))));
        assert!(matches!(parse_reply("", None), Err(LlmFailure::Malformed(_))));
        assert_eq!(parse_reply(r#"{"type":"chat","speak":"hi"}"#, Some("length")), Err(LlmFailure::Truncated));
        assert!(matches!(parse_reply("[1, 2]", None), Err(LlmFailure::Malformed(_))));
    }

    #[test]
    fn a_chat_reply_is_spoken_sentence_by_sentence_as_it_comes_and_a_command_never_early() {
        let reply = r#"{"requires_trust": 0, "type": "chat", "command": null, "speak": "The moon is far. It is 384000 km \"away\"! Want more?"}"#;
        let mut spoken = Vec::new();
        let mut said = 0;
        for end in 1..=reply.len() {
            if let Some(speech) = speech_so_far(&reply[..end]) {
                let whole = whole_sentences(&speech);
                if whole > said {
                    spoken.push(speech[said..whole].to_owned());
                    said = whole;
                }
            }
        }
        assert_eq!(spoken, ["The moon is far. ", "It is 384000 km \"away\"! "]);
        let decision = parse_reply(reply, Some("stop")).expect("a decision");
        assert_eq!(
            decision.speak.strip_prefix(&spoken.concat()),
            Some("Want more?"),
            "the rest comes with the decision"
        );

        let command = r#"{"requires_trust": 2, "type": "command", "command": "move forward", "speak": "Moving. Now. "#;
        assert_eq!(speech_so_far(command), None, "a command is judged whole before a word of it is said");
        assert_eq!(speech_so_far(r#"{"requires_trust": 0, "type": "ch"#), None);
        assert_eq!(whole_sentences("Hello there. How"), 13);
        assert_eq!(whole_sentences("Dr. Who"), 4);
        assert_eq!(whole_sentences("No end yet"), 0);
    }

    /// Found by fuzzing (tests/integration/fuzz.rs): a repeated key, prose or a nested object could make a
    /// command's reply look like a chat while it streamed.
    #[test]
    fn only_the_objects_own_distinct_fields_are_streamed_or_read() {
        let repeated = r#"{"type":"chat","command":null,"type":"command","speak":"The moon is far. It is"#;
        assert_eq!(speech_so_far(repeated), None);
        let failure = parse_reply(&format!(r#"{repeated} away."}}"#), Some("stop")).unwrap_err();
        assert!(failure.to_string().contains(r#"the key "type" appears twice"#), "{failure}");
        let prose = r#"I would say "type": "chat", "speak": "Hello. " and then {"type":"command","speak":"Go. "#;
        assert_eq!(speech_so_far(prose), None, "prose before the object is not the object");
        let nested = r#"{"a":{"type":"chat","speak":"Hi. "},"type":"command","command":"forward","speak":"Go. "#;
        assert_eq!(speech_so_far(nested), None, "a nested object's fields are not the reply's");
        let value_named_type = r#"{"speak":"type","type":"chat","speak2":1,"speak":"x"#;
        assert_eq!(speech_so_far(value_named_type), None, "a repeated speak");
        let late_type = r#"{"requires_trust":[0,{"type":"x"}],"speak":"Hello there. And","type":"chat"}"#;
        assert_eq!(speech_so_far(late_type).as_deref(), Some("Hello there. And"), "any order, nesting skipped");
    }

    #[test]
    fn the_schema_bounds_every_field_and_ties_the_command_to_the_type() {
        let schema = decision_schema();
        let shapes = schema["anyOf"].as_array().expect("anyOf");
        let [command, chat] = shapes.as_slice() else { panic!("two shapes: {schema}") };
        let order =
            |shape: &Value| shape["properties"].as_object().expect("properties").keys().cloned().collect::<Vec<_>>();
        assert_eq!(order(command), ["requires_trust", "type", "command", "speak"], "the grammar follows this order");
        assert_eq!(command["properties"]["command"]["maxLength"], 80);
        assert_eq!(command["properties"]["speak"]["maxLength"], 200);
        assert_eq!(command["properties"]["requires_trust"]["maximum"], 3);
        assert_eq!(chat["properties"]["command"]["type"], "null");
        // Every reply the schema admits reads back as a decision.
        let admitted = r#"{"type": "chat", "command": null, "speak": "Hi!", "requires_trust": 0}"#;
        assert!(serde_json::from_str::<LlmDecision>(admitted).is_ok());
    }

    proptest! {
        #[test]
        fn streamed_speech_is_always_a_start_of_the_final_speech(speak in "[A-Za-z .!?,\"\\\\]{1,80}", cut in 0usize..200) {
            let speak_json = serde_json::to_string(&speak).unwrap();
            let reply = format!(r#"{{"requires_trust":0,"type":"chat","command":null,"speak":{speak_json}}}"#);
            let partial = &reply[..reply.char_indices().map(|(at, _)| at).nth(cut).unwrap_or(reply.len())];
            if let (Some(so_far), Ok(decision)) = (speech_so_far(partial), parse_reply(&reply, Some("stop"))) {
                let whole = &so_far[..whole_sentences(&so_far)];
                prop_assert!(decision.speak.starts_with(whole.trim_end()), "{whole:?} / {:?}", decision.speak);
            }
        }

        #[test]
        fn parsing_never_panics(content in "\\PC{0,200}", finish in proptest::option::of("(stop|length|[a-z]{0,6})")) {
            if let Ok(reply) = parse_reply(&content, finish.as_deref()) {
                prop_assert!(reply.requires_trust <= 3);
                let decision = reply.decision(&Grammar::default());
                prop_assert!(!decision.speak.is_empty());
                prop_assert!(decision.kind == DecisionKind::Command || decision.command.is_none());
            }
        }
    }
}
