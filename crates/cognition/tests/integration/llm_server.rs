//! The `llm` child's faults, with stand-ins only for what the real llama-server cannot do on demand
//! (the real server is supervised in the root crate's real-engine tests).

use std::os::unix::fs::PermissionsExt as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use botronka_bus::ActorContext;
use botronka_cognition::llm::LlmSettings;
use botronka_cognition::server::{ServerError, ServerSettings, ServerSpec, run_llm_server};
use botronka_testkit::test_bus;
use tokio_util::sync::CancellationToken;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn client(port: u16) -> LlmSettings {
    LlmSettings {
        url: format!("http://127.0.0.1:{port}"),
        model: "local".into(),
        system_prompt: "You are a robot.".into(),
        examples: Vec::new(),
        temperature: 0.0,
        max_tokens: 64,
        seed: 1,
        connect_timeout: Duration::from_millis(200),
        request_timeout: Duration::from_secs(1),
        retries: 0,
        stream: true,
    }
}

/// A stand-in executable with this shell body.
fn script(dir: &Path, body: &str) -> PathBuf {
    let path = dir.join("llama-server");
    std::fs::write(&path, format!("#!/bin/sh\n{body}\n")).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    path
}

fn settings(binary: PathBuf, model: PathBuf) -> ServerSettings {
    let port = free_port();
    ServerSettings {
        spawn: Some(ServerSpec { binary, model, chat_template: None, port, threads: 1, context: 512 }),
        client: client(port),
        startup_timeout: Duration::from_secs(1),
        health_every: Duration::from_secs(1),
    }
}

fn ctx() -> ActorContext {
    ActorContext::new(test_bus(), CancellationToken::new())
}

#[tokio::test]
async fn a_missing_model_is_named_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("absent.gguf");
    let error = run_llm_server(ctx(), settings(script(dir.path(), "exit 0"), model.clone())).await.unwrap_err();
    assert_eq!(error.to_string(), format!("llama-server's model {} does not exist", model.display()));
}

#[tokio::test]
async fn a_server_that_exits_at_once_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.gguf");
    std::fs::write(&model, b"GGUF").unwrap();
    let error = run_llm_server(ctx(), settings(script(dir.path(), "exit 3"), model)).await.unwrap_err();
    assert!(error.to_string().contains("exited"), "{error}");
}

#[tokio::test]
async fn a_server_that_never_gets_ready_times_out_and_is_killed() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.gguf");
    std::fs::write(&model, b"GGUF").unwrap();
    let error =
        run_llm_server(ctx(), settings(script(dir.path(), "while true; do sleep 0.1; done"), model)).await.unwrap_err();
    assert!(matches!(error, ServerError::NotReady(_)), "{error}");
    assert!(error.to_string().contains("did not become ready"), "{error}");
    // kill_on_drop sends SIGKILL: the stand-in is gone.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(!stand_in_running(dir.path()), "the stand-in is still running");
}

/// A stand-in made by [`script`] in `dir` is still running.
fn stand_in_running(dir: &Path) -> bool {
    let running = std::process::Command::new("pgrep")
        .args(["-f", &dir.join("llama-server").display().to_string()])
        .output()
        .unwrap();
    !running.stdout.is_empty()
}

#[tokio::test]
async fn an_external_server_is_only_watched_until_shutdown() {
    let shutdown = CancellationToken::new();
    let ctx = ActorContext::new(test_bus(), shutdown.clone());
    let external = ServerSettings {
        spawn: None,
        client: client(free_port()),
        startup_timeout: Duration::from_secs(1),
        health_every: Duration::from_millis(100),
    };
    let watching = tokio::spawn(run_llm_server(ctx, external));
    tokio::time::sleep(Duration::from_millis(350)).await;
    assert!(!watching.is_finished(), "an unreachable external server is not a failure of this child");
    shutdown.cancel();
    assert!(watching.await.unwrap().is_ok());
}

/// A server that answers `/health` once (ready) and then only 503 while it keeps running: the
/// child asks every `health_every`, and fails on the third miss in a row, never before.
#[tokio::test]
async fn three_failed_health_checks_in_a_row_fail_the_child_and_stop_the_server() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.gguf");
    std::fs::write(&model, b"GGUF").unwrap();
    let log = dir.path().join("health.log");
    let body = format!(
        r#"exec python3 -c '
import sys, http.server
port = int(sys.argv[sys.argv.index("--port") + 1])
class Health(http.server.BaseHTTPRequestHandler):
    answered = 0
    def do_GET(self):
        Health.answered += 1
        with open("{log}", "a") as log:
            log.write(self.path + "\n")
        self.send_response(200 if Health.answered == 1 else 503)
        self.send_header("Content-Length", "0")
        self.end_headers()
    def log_message(self, *args):
        pass
http.server.HTTPServer(("127.0.0.1", port), Health).serve_forever()
' "$@""#,
        log = log.display()
    );
    let mut settings = settings(script(dir.path(), &body), model);
    settings.startup_timeout = Duration::from_secs(10);
    settings.health_every = Duration::from_millis(300);
    let error = run_llm_server(ctx(), settings).await.unwrap_err();
    assert!(matches!(error, ServerError::Unhealthy), "{error}");
    let asked = std::fs::read_to_string(&log).unwrap();
    assert_eq!(asked.lines().collect::<Vec<_>>(), ["/health"; 4], "ready once, then exactly three misses");
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(!stand_in_running(dir.path()), "the unhealthy server was stopped");
}

#[tokio::test]
async fn once_ready_the_prompt_cache_is_warmed_with_what_every_request_begins_with() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.gguf");
    std::fs::write(&model, b"GGUF").unwrap();
    let log = dir.path().join("requests.log");
    let body = format!(
        r#"exec python3 -c '
import sys, http.server
port = int(sys.argv[sys.argv.index("--port") + 1])
class Server(http.server.BaseHTTPRequestHandler):
    def do_GET(self):
        self.send_response(200)
        self.send_header("Content-Length", "0")
        self.end_headers()
    def do_POST(self):
        body = self.rfile.read(int(self.headers["Content-Length"]))
        with open("{log}", "ab") as log:
            log.write(self.path.encode() + b" " + body + b"\n")
        self.send_response(500)
        self.send_header("Content-Length", "0")
        self.end_headers()
    def log_message(self, *args):
        pass
http.server.HTTPServer(("127.0.0.1", port), Server).serve_forever()
' "$@""#,
        log = log.display()
    );
    let mut settings = settings(script(dir.path(), &body), model);
    settings.startup_timeout = Duration::from_secs(10);
    let ctx = ctx();
    let shutdown = ctx.shutdown.clone();
    let child = tokio::spawn(run_llm_server(ctx, settings));
    let mut asked = String::new();
    for _ in 0..100 {
        asked = std::fs::read_to_string(&log).unwrap_or_default();
        if !asked.is_empty() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    shutdown.cancel();
    child.await.unwrap().expect("a failed warm-up is only a warning: the server still serves");
    let (path, request) = asked.trim().split_once(' ').expect("one request was made");
    assert_eq!(path, "/v1/chat/completions");
    let request: serde_json::Value = serde_json::from_str(request).expect("JSON");
    assert_eq!(request["messages"][0]["content"], "You are a robot.", "it begins as every request does");
    assert_eq!(request["max_tokens"], 1);
}
