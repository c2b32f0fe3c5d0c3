//! Cognition: the agent that decides what the robot says and does, and the policy gate.
//!
//! Child run by the supervisor:
//!
//! | child | entry | inputs | outputs |
//! |---|---|---|---|
//! | `llm` | [`server::run_llm_server`] | `llm.server` settings, llama-server's `/health` | a spawned llama-server (or only watches an external one) |
//! | `agent` | [`run_agent`] | `UtteranceTranscribed`, state `watch` (who is here, with what trust, whether an OWNER is in view) | `ReplyDecided`, `Say`, `LlmThinkingChanged`, `AgentFailed`, `Beep`, `PeopleRequested`, `Stop`; authorised motion on actuation's channel; people jobs on the people desk |
//!
//! Timing rules and their keys:
//! - every turn must be answered within `agent.turn_deadline_s` of the end of speech (thesis FR-4);
//! - LLM requests time out after `llm.timeout_s`;
//! - people administration ([`admin`]): a newcomer may introduce themself while an OWNER is in view or
//!   was within `agent.owner_approval_window_s`; the owner's "yes" counts for `agent.approval_timeout_s`;
//!   registration then beeps a countdown of `agent.countdown_steps` beeps `agent.countdown_interval_s`
//!   apart while perception samples the face, and waits at most `agent.registration_timeout_s` for its
//!   answer (every other change too); the wait never blocks the next turn.
//!
//! - the spawned llama-server must answer `/health` within `llm.server.startup_timeout_s`, is asked
//!   every `llm.server.health_every_s` and restarted after three failures in a row.
//!
//! Failure behaviour: `llm` degrades to `no_llm` (the fast path answers alone); the agent degrades to `no_agent` (only stop requests act); the state store ends THINKING
//! when the agent fails.
//!
//! The parts, from the pure to the real:
//! - the fast path ([`answer`]: the Python prototype's intents on words and phrases, and every
//!   phrase the motion grammar knows; system requests become commands the gate refuses);
//! - the gate ([`judge`]: motion through the policy gate, beeps, speech; everything else refused aloud);
//! - people administration by voice ([`admin`]);
//! - the agent's pure core ([`AgentCore`]: one turn after another, the LLM consulted within the
//!   turn's deadline, a stop carried out meanwhile, memory per person), which `botronka chat` and
//!   `botronka replay` run too;
//! - the llama-server client ([`llm`]: schema from the Rust type, `json_schema` response format,
//!   defensive parsing, retries only for unreachable servers, readiness through `/health`);
//! - the agent child, the core's async shell ([`run_agent`]), and llama-server spawned and
//!   supervised as the `llm` child ([`server`]).

use botronka_bus::Trust;
use botronka_bus::config::{Checker, Seconds, Validate};
use serde::{Deserialize, Serialize};

pub mod admin;
mod agent;
pub mod core;
mod fast;
pub mod gate;
pub mod llm;
pub mod server;
mod shell;
pub mod turn_end;

pub use agent::{AgentRules, FALLBACK, Outcome, TOO_SLOW, administration, decide, needs_llm};
pub use core::{
    AgentCore, Consultation, CoreSettings, Effect, Heard, Input, MEMORY, Now, PeopleRules, SPEAKING_RESERVE,
};
pub use fast::{ClockTime, FastAnswer, Rule, answer, words};
pub use gate::{Action, Verdict, judge};
pub use shell::{AgentSettings, MOTION_ANSWER_TIMEOUT, clock_at, clock_now, consult, run_agent};

/// `[cognition]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CognitionConfig {
    /// The agent child's rules and timings (`[cognition.agent]`).
    pub agent: AgentConfig,
    /// The LLM client and the llama-server it talks to (`[cognition.llm]`).
    pub llm: LlmConfig,
}

/// `[cognition.agent]`: who may ask for motion, the turn deadline, people administration, fillers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// Motion needs at least this trust.
    pub min_motion_trust: Trust,
    /// Every turn is answered within this long of the end of speech; 2 to 120 s.
    pub turn_deadline_s: Seconds,
    /// A new person may introduce themself while an OWNER is in view or was within this long.
    pub owner_approval_window_s: Seconds,
    /// The owner's "yes" counts for this long after the robot asked.
    pub approval_timeout_s: Seconds,
    /// Longest wait for perception's answer to a registration, trust change or forget; 1 to 120 s.
    pub registration_timeout_s: Seconds,
    /// Beeps in the countdown played while perception samples a new face; 1 to 10.
    pub countdown_steps: u32,
    /// Time between the countdown's beeps; 0.05 to 5 s.
    pub countdown_interval_s: Seconds,
    /// Speak a filler while the LLM thinks.
    pub filler_speech: bool,
    /// Filler phrases, spoken round-robin; must not be empty while `filler_speech` is on.
    pub fillers: Vec<String>,
}

/// `[cognition.llm]`: the llama-server the agent asks when no fast-path rule answers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LlmConfig {
    /// Ask the LLM when no fast-path rule answers; off, the robot answers with a spoken fallback.
    pub enabled: bool,
    /// Base URL of llama-server's OpenAI-compatible API.
    pub url: String,
    /// Sent as every request's `model` (a llama-server with one model loaded answers with that one).
    pub model: String,
    /// One request never takes longer (the turn's deadline may cut it shorter); 1 to 120 s.
    pub timeout_s: Seconds,
    /// Sampling temperature, 0 to 2; low keeps a small model's decisions steady.
    pub temperature: f64,
    /// Most tokens generated per reply, 16 to 4096; a reply cut off there is refused as truncated.
    pub max_tokens: u32,
    /// Send the example turns before the user's.
    pub few_shot: bool,
    /// The first message of every request; must not be blank.
    pub system_prompt: String,
    /// Few-shot exchanges, sent only when `few_shot` is on; each reply must parse as a decision.
    pub examples: Vec<llm::Example>,
    /// Longest wait to connect to the server; 0.1 to 30 s.
    pub connect_timeout_s: Seconds,
    /// Retries when the server cannot be reached (never for slow or bad answers).
    pub retries: u32,
    /// Sampling seed, so the same question gets the same answer.
    pub seed: i64,
    /// Ask for the completion streamed and say a chat reply's whole sentences while the rest is
    /// generated; off, the whole reply is generated before any of it is said.
    pub stream: bool,
    /// Whether the robot spawns and supervises llama-server itself (`[cognition.llm.server]`).
    pub server: server::LlmServerConfig,
}

impl LlmConfig {
    /// The port of `url` (80 when it names none).
    pub fn port(&self) -> u16 {
        let authority = self.url.split("://").nth(1).unwrap_or(&self.url).split('/').next().unwrap_or_default();
        authority.rsplit_once(':').and_then(|(_, port)| port.parse().ok()).unwrap_or(80)
    }

    /// `url` names this machine (a spawned server listens on 127.0.0.1 only).
    fn url_is_loopback(&self) -> bool {
        let rest = self.url.split("://").nth(1).unwrap_or_default();
        rest.starts_with("127.0.0.1") || rest.starts_with("localhost") || rest.starts_with("[::1]")
    }

    /// The client's settings; `deadline` bounds one request.
    pub fn client_settings(&self) -> llm::LlmSettings {
        llm::LlmSettings {
            url: self.url.clone(),
            model: self.model.clone(),
            system_prompt: self.system_prompt.clone(),
            examples: if self.few_shot { self.examples.clone() } else { Vec::new() },
            temperature: self.temperature,
            max_tokens: self.max_tokens,
            seed: self.seed,
            connect_timeout: self.connect_timeout_s.duration(),
            request_timeout: self.timeout_s.duration(),
            retries: self.retries,
            stream: self.stream,
        }
    }
}

impl Validate for CognitionConfig {
    fn validate(&self, check: &mut Checker) {
        check.section("agent", &self.agent);
        check.section("llm", &self.llm);
    }
}

impl Validate for AgentConfig {
    fn validate(&self, check: &mut Checker) {
        check.require("min_motion_trust", self.min_motion_trust >= Trust::Friend, || {
            format!("{} would let strangers drive the robot: expected FRIEND or OWNER", self.min_motion_trust)
        });
        check.seconds("owner_approval_window_s", self.owner_approval_window_s, 0.0..=300.0);
        check.seconds("approval_timeout_s", self.approval_timeout_s, 1.0..=300.0);
        check.seconds("turn_deadline_s", self.turn_deadline_s, 2.0..=120.0);
        check.seconds("registration_timeout_s", self.registration_timeout_s, 1.0..=120.0);
        check.range("countdown_steps", self.countdown_steps, 1..=10);
        check.seconds("countdown_interval_s", self.countdown_interval_s, 0.05..=5.0);
        check.require("fillers", !self.filler_speech || !self.fillers.is_empty(), || {
            "is empty while filler_speech is on: expected at least one phrase".into()
        });
    }
}

impl Validate for LlmConfig {
    fn validate(&self, check: &mut Checker) {
        check.require("url", self.url.starts_with("http://") || self.url.starts_with("https://"), || {
            format!("{:?}: expected an http:// URL such as \"http://127.0.0.1:8080\"", self.url)
        });
        check.seconds("timeout_s", self.timeout_s, 1.0..=120.0);
        check.range("temperature", self.temperature, 0.0..=2.0);
        check.range("max_tokens", self.max_tokens, 16..=4096);
        check.require("system_prompt", !self.system_prompt.trim().is_empty(), || "is empty: expected a prompt".into());
        check.seconds("connect_timeout_s", self.connect_timeout_s, 0.1..=30.0);
        check.range("retries", self.retries, 0..=10);
        check.section("server", &self.server);
        check.require("url", !self.server.spawn || self.url_is_loopback(), || {
            format!("{:?} is not this machine, but server.spawn starts llama-server on 127.0.0.1: expected http://127.0.0.1:PORT", self.url)
        });
        for (index, example) in self.examples.iter().enumerate() {
            check.require("examples", llm::parse_reply(&example.reply, None).is_ok(), || {
                format!("example {} has a reply that is not a decision: expected JSON such as {{\"type\": \"chat\", \"speak\": \"Hi!\"}}", index + 1)
            });
        }
    }
}

/// The policy gate's rule: who may move the robot.
impl From<&AgentConfig> for botronka_bus::policy::MotionPolicy {
    fn from(agent: &AgentConfig) -> botronka_bus::policy::MotionPolicy {
        botronka_bus::policy::MotionPolicy { min_motion_trust: agent.min_motion_trust }
    }
}
