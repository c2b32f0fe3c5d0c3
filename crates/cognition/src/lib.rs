//! Cognition: the agent that decides what the robot says and does, and the policy gate.
//!
//! Child run by the supervisor:
//!
//! | child | entry | inputs | outputs |
//! |---|---|---|---|
//! | `agent` | [`run_agent`] | `UtteranceTranscribed`, state `watch` (who is here, with what trust), `PeopleAnswered` | `ReplyDecided`, `Say`, `LlmThinkingChanged`, `AgentFailed`, `Beep`, `PeopleRequested`, `Stop`; authorised motion on actuation's channel |
//!
//! Timing rules and their keys (seed §7):
//! - every turn must be answered within `agent.turn_deadline_s` of the end of speech (thesis FR-4);
//! - LLM requests time out after `llm.timeout_s`;
//! - registration: a countdown of `agent.countdown_steps` beeps `agent.countdown_interval_s` apart,
//!   then at most `agent.registration_timeout_s` for perception's answer.
//!
//! Failure behaviour: degrades to `no_agent` (only stop requests act); the state store ends THINKING
//! when the agent fails.
//!
//! Built so far: configuration. Fast path, LLM client, policy gate and people administration come with
//! the cognition issue; until then the agent answers nothing.

use botronka_bus::config::{Checker, Validate};
use botronka_bus::{ActorContext, Source, Trust};
use serde::{Deserialize, Serialize};

/// `[cognition]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CognitionConfig {
    pub agent: AgentConfig,
    pub llm: LlmConfig,
}

/// `[cognition.agent]` (seed §1.3 `agent`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// Motion needs at least this trust.
    pub min_motion_trust: Trust,
    /// People administration needs this trust.
    pub owner_trust: Trust,
    pub turn_deadline_s: f64,
    pub registration_timeout_s: f64,
    pub countdown_steps: u32,
    pub countdown_interval_s: f64,
    /// Speak a filler while the LLM thinks.
    pub filler_speech: bool,
    pub fillers: Vec<String>,
}

/// `[cognition.llm]` (seed §7.5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LlmConfig {
    /// Base URL of llama-server's OpenAI-compatible API.
    pub url: String,
    pub model: String,
    pub timeout_s: f64,
    pub temperature: f64,
    pub max_tokens: u32,
    /// Send the example turns before the user's.
    pub few_shot: bool,
    pub system_prompt: String,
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
        check.require("owner_trust", self.owner_trust == Trust::Owner, || {
            format!("{}: expected OWNER", self.owner_trust)
        });
        check.range("turn_deadline_s", self.turn_deadline_s, 2.0..=120.0);
        check.range("registration_timeout_s", self.registration_timeout_s, 1.0..=120.0);
        check.range("countdown_steps", self.countdown_steps, 1..=10);
        check.range("countdown_interval_s", self.countdown_interval_s, 0.05..=5.0);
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
        check.range("timeout_s", self.timeout_s, 1.0..=120.0);
        check.range("temperature", self.temperature, 0.0..=2.0);
        check.range("max_tokens", self.max_tokens, 16..=4096);
        check.require("system_prompt", !self.system_prompt.trim().is_empty(), || "is empty: expected a prompt".into());
    }
}

/// The agent child. Answers nothing yet (see the crate docs).
pub async fn run_agent(ctx: ActorContext, _config: &CognitionConfig) -> Result<(), std::convert::Infallible> {
    ctx.idle_until_shutdown(Source::Agent, "no agent in this build yet: nothing is answered").await;
    Ok(())
}
