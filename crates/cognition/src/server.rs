//! The `llm` child: llama-server as an external service, or spawned and supervised by botronka.
//!
//! ```text
//!  external (spawn = false) ── reports readiness changes of `llm.url`, never restarts anything
//!  spawned  (spawn = true)  ── start ─▶ wait for /health (≤ startup_timeout_s)
//!        ─▶ warm the prompt cache (one request of the system prompt and examples) ─▶ Ready
//!        Ready ── exits ─────────────────▶ error: the supervisor restarts it with backoff
//!        Ready ── /health fails 3× in a row (every health_every_s) ─▶ killed, error, restarted
//!        any   ── shutdown ─────────────▶ killed and reaped, Ok
//! ```
//!
//! The process is owned by the child's task (`kill_on_drop`), so a panicking or aborted child
//! never leaves a server behind. The agent needs none of this to be safe: while the server is not
//! ready its requests fail fast and the robot answers with the fast path or a spoken fallback.

use std::path::PathBuf;
use std::process::Stdio;
use std::time::Duration;

use botronka_bus::config::{Checker, Seconds, Validate};
use botronka_bus::{ActorContext, Source};
use serde::{Deserialize, Serialize};

use crate::llm::{LlamaServer, LlmFailure, LlmSettings};

/// `[cognition.llm.server]`: whether the robot starts and supervises llama-server itself, and how.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LlmServerConfig {
    /// Start llama-server and supervise it; off, `llm.url` is an external service.
    pub spawn: bool,
    /// The llama-server executable: a path, or a name looked up in `PATH`.
    pub binary: String,
    /// The GGUF model, in `paths.models_dir` unless absolute.
    pub model: String,
    /// A Jinja chat template for models without one of their own; empty for the model's own.
    pub chat_template: String,
    /// Inference threads; 0 = the cores less one, at least one.
    pub threads: u32,
    /// Context length, tokens.
    pub context: u32,
    /// Loading the model may take this long.
    pub startup_timeout_s: Seconds,
    /// `/health` is asked this often; three failures in a row restart the server.
    pub health_every_s: Seconds,
}

impl Validate for LlmServerConfig {
    fn validate(&self, check: &mut Checker) {
        check.require("binary", !self.spawn || !self.binary.trim().is_empty(), || {
            "is empty while spawn is on: expected the llama-server executable".into()
        });
        check.require("model", !self.spawn || !self.model.trim().is_empty(), || {
            "is empty while spawn is on: expected a GGUF file".into()
        });
        check.range("threads", self.threads, 0..=64);
        check.range("context", self.context, 256..=131_072);
        check.seconds("startup_timeout_s", self.startup_timeout_s, 1.0..=600.0);
        check.seconds("health_every_s", self.health_every_s, 0.5..=600.0);
    }
}

/// How to start llama-server, resolved from the configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct ServerSpec {
    /// The llama-server executable: a path, or a name looked up in `PATH`.
    pub binary: PathBuf,
    /// The GGUF model file (`-m`), resolved against `paths.models_dir`.
    pub model: PathBuf,
    /// The GGUF's chat template when it has none of its own (Gemma 3 base models).
    pub chat_template: Option<PathBuf>,
    /// The port to listen on, on 127.0.0.1 only: the port of `llm.url`.
    pub port: u16,
    /// Inference threads (`-t`), already resolved: never 0.
    pub threads: u32,
    /// Context length in tokens (`-c`).
    pub context: u32,
}

/// A llama-server process on loopback, killed when dropped.
#[derive(Debug)]
pub struct LlamaProcess {
    child: tokio::process::Child,
    url: String,
}

impl LlamaProcess {
    /// Starts the server (`OMP_WAIT_POLICY=PASSIVE`, so an idle server does not spin a core).
    pub fn spawn(spec: &ServerSpec) -> std::io::Result<LlamaProcess> {
        let mut command = tokio::process::Command::new(&spec.binary);
        command
            .arg("-m")
            .arg(&spec.model)
            .args(["--host", "127.0.0.1", "--port", &spec.port.to_string()])
            .args(["-c", &spec.context.to_string(), "-t", &spec.threads.to_string()])
            .env("OMP_WAIT_POLICY", "PASSIVE")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .kill_on_drop(true);
        if let Some(template) = &spec.chat_template {
            command.arg("--chat-template-file").arg(template);
        }
        let child = command.spawn()?;
        Ok(LlamaProcess { child, url: format!("http://127.0.0.1:{}", spec.port) })
    }

    /// The base URL it listens on, `http://127.0.0.1:<port>`.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The operating system's process id, while it runs.
    pub fn id(&self) -> Option<u32> {
        self.child.id()
    }

    /// Waits until the model is loaded; fails if the process exits or `within` passes.
    pub async fn wait_ready(&mut self, client: &LlamaServer, within: Duration) -> Result<(), LlmFailure> {
        let deadline = tokio::time::Instant::now() + within;
        while tokio::time::Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Err(LlmFailure::Unreachable {
                    url: self.url.clone(),
                    reason: format!("llama-server exited: {status}"),
                });
            }
            if client.ready().await {
                return Ok(());
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        Err(LlmFailure::Timeout(within))
    }

    /// Kills the server and reaps it.
    pub async fn stop(mut self) {
        if let Err(error) = self.child.kill().await {
            tracing::warn!(%error, "llama-server could not be killed");
        }
    }
}

/// Why the `llm` child stopped; the supervisor restarts it.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// A file the server needs is not there; checked before it is started.
    #[error("llama-server's {what} {path} does not exist")]
    Missing {
        /// Which file: `"model"` or `"chat template"`.
        what: &'static str,
        /// Where it was looked for.
        path: PathBuf,
    },
    /// The executable could not be started.
    #[error("cannot start llama-server {binary}: {source}")]
    Spawn {
        /// The executable as configured.
        binary: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The client could not be built, or the server exited or was not ready within `startup_timeout_s`.
    #[error("llama-server did not become ready: {0}")]
    NotReady(LlmFailure),
    /// The server exited after it had become ready.
    #[error("llama-server exited: {0}")]
    Exited(std::process::ExitStatus),
    /// `/health` failed three times in a row (the server is killed), or the process could not be waited on.
    #[error("llama-server stopped answering /health")]
    Unhealthy,
}

/// Failed health checks in a row that restart the server.
const UNHEALTHY_AFTER: u32 = 3;

/// What the `llm` child needs.
#[derive(Clone, Debug)]
pub struct ServerSettings {
    /// `None`: an external service, only watched.
    pub spawn: Option<ServerSpec>,
    /// The client that asks `/health`.
    pub client: LlmSettings,
    /// A spawned server's `/health` must answer within this long of its start.
    pub startup_timeout: Duration,
    /// `/health` is asked this often; three failures in a row restart a spawned server.
    pub health_every: Duration,
}

/// Runs until shutdown (see the module docs).
pub async fn run_llm_server(ctx: ActorContext, settings: ServerSettings) -> Result<(), ServerError> {
    let client = LlamaServer::new(settings.client.clone()).map_err(ServerError::NotReady)?;
    let Some(spec) = &settings.spawn else {
        return watch_external(&ctx, &client, settings.health_every).await;
    };
    let files = [("model", Some(&spec.model)), ("chat template", spec.chat_template.as_ref())];
    for (what, path) in files {
        if let Some(path) = path.filter(|path| !path.is_file()) {
            return Err(ServerError::Missing { what, path: path.clone() });
        }
    }
    let mut process =
        LlamaProcess::spawn(spec).map_err(|source| ServerError::Spawn { binary: spec.binary.clone(), source })?;
    tracing::info!(pid = process.id(), url = process.url(), model = %spec.model.display(), "llama-server started");
    tokio::select! {
        () = ctx.shutdown.cancelled() => {
            process.stop().await;
            return Ok(());
        }
        ready = process.wait_ready(&client, settings.startup_timeout) => ready.map_err(ServerError::NotReady)?,
    }
    tracing::info!(url = process.url(), "llama-server is ready");
    tokio::select! {
        () = ctx.shutdown.cancelled() => {
            process.stop().await;
            return Ok(());
        }
        warmed = client.warm_up() => match warmed {
            Ok(()) => tracing::info!("llama-server's prompt cache holds the system prompt and the examples"),
            Err(error) => tracing::warn!(%error, "llama-server's prompt cache was not warmed"),
        },
    }
    let mut health = tokio::time::interval(settings.health_every);
    health.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut failures = 0;
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => {
                process.stop().await;
                tracing::info!("llama-server stopped");
                return Ok(());
            }
            status = process.child.wait() => {
                return Err(status.map_or(ServerError::Unhealthy, ServerError::Exited));
            }
            _ = health.tick() => {
                if client.ready().await {
                    failures = 0;
                } else {
                    failures += 1;
                    tracing::warn!(failures, "llama-server did not answer /health");
                    if failures == UNHEALTHY_AFTER {
                        process.stop().await;
                        return Err(ServerError::Unhealthy);
                    }
                }
            }
        }
    }
}

/// An external server is only watched: its readiness changes are logged.
async fn watch_external(ctx: &ActorContext, client: &LlamaServer, every: Duration) -> Result<(), ServerError> {
    tracing::info!(child = %Source::Llm, "llama-server is an external service; watching its /health");
    let mut health = tokio::time::interval(every);
    health.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut ready = None;
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => return Ok(()),
            _ = health.tick() => {
                let now = client.ready().await;
                if ready != Some(now) {
                    if now {
                        tracing::info!("the external llama-server is ready");
                    } else {
                        tracing::warn!("the external llama-server is not ready; the fast path answers alone");
                    }
                    ready = Some(now);
                }
            }
        }
    }
}
