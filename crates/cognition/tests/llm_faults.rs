//! Fault injection for the llama-server client, with a tiny loopback server that misbehaves on
//! purpose: what the real server cannot do on demand (garbage, hangs, errors, being absent).
//! Real time, short timeouts; the real server is tested in `llama_server.rs`.

use std::time::Duration;

use botronka_cognition::llm::{LlamaServer, Llm, LlmDecision, LlmFailure, LlmRequest, LlmSettings};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;

/// Serves every connection with `respond` (or holds it open when `None`); returns the base URL.
async fn serve(respond: Option<String>) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("loopback port");
    let url = format!("http://{}", listener.local_addr().expect("address"));
    tokio::spawn(async move {
        loop {
            let Ok((mut socket, _)) = listener.accept().await else { return };
            let respond = respond.clone();
            tokio::spawn(async move {
                let mut request = vec![0; 65536];
                let _ = socket.read(&mut request).await;
                match respond {
                    Some(response) => {
                        let _ = socket.write_all(response.as_bytes()).await;
                    }
                    None => tokio::time::sleep(Duration::from_secs(30)).await,
                }
            });
        }
    });
    url
}

fn http(status: &str, body: &str) -> String {
    format!(
        "HTTP/1.1 {status}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
        body.len()
    )
}

fn client(url: String) -> LlamaServer {
    LlamaServer::new(LlmSettings {
        url,
        model: "local".into(),
        system_prompt: "You are Botronka.".into(),
        examples: Vec::new(),
        temperature: 0.0,
        max_tokens: 64,
        seed: 42,
        connect_timeout: Duration::from_millis(500),
        request_timeout: Duration::from_millis(800),
        retries: 2,
    })
    .expect("client")
}

async fn ask(url: String) -> Result<LlmDecision, LlmFailure> {
    client(url).decide(&LlmRequest { utterance: "tell me a joke".into(), history: Vec::new() }).await
}

fn completion(content: &str, finish: &str) -> String {
    let body =
        serde_json::json!({ "choices": [{ "message": { "content": content }, "finish_reason": finish }] }).to_string();
    http("200 OK", &body)
}

#[tokio::test]
async fn a_good_reply_is_a_decision() {
    let url =
        serve(Some(completion(r#"{"type":"chat","speak":"Hi!","command":null,"requires_trust":0}"#, "stop"))).await;
    assert_eq!(ask(url).await.expect("decision").speak, "Hi!");
}

#[tokio::test]
async fn garbage_output_is_malformed() {
    let url = serve(Some(completion("}}{{ not json", "stop"))).await;
    assert!(matches!(ask(url).await, Err(LlmFailure::Malformed(_))));
    let url = serve(Some(http("200 OK", "<html>hello</html>"))).await;
    assert!(matches!(ask(url).await, Err(LlmFailure::Malformed(_))));
    let url = serve(Some(http("200 OK", r#"{"choices": []}"#))).await;
    assert!(matches!(ask(url).await, Err(LlmFailure::Malformed(_))));
}

#[tokio::test]
async fn a_reply_cut_at_max_tokens_is_a_failure() {
    let url = serve(Some(completion(r#"{"type":"chat","speak":"Once upon a"#, "length"))).await;
    assert_eq!(ask(url).await, Err(LlmFailure::Truncated));
}

#[tokio::test]
async fn http_errors_name_their_status() {
    let url = serve(Some(http("503 Service Unavailable", r#"{"error":"Loading model"}"#))).await;
    assert!(matches!(ask(url).await, Err(LlmFailure::Http { status: 503, .. })));
}

#[tokio::test]
async fn a_hanging_server_times_out() {
    let url = serve(None).await;
    assert!(matches!(ask(url).await, Err(LlmFailure::Timeout(_))));
}

#[tokio::test]
async fn a_refused_connection_is_retried_then_reported() {
    // Bind and drop: nothing listens on this port any more.
    let port = TcpListener::bind("127.0.0.1:0").await.expect("port").local_addr().expect("address").port();
    let url = format!("http://127.0.0.1:{port}");
    let started = tokio::time::Instant::now();
    let failure = ask(url).await.expect_err("refused");
    assert!(matches!(failure, LlmFailure::Unreachable { .. }), "{failure}");
    assert!(started.elapsed() >= Duration::from_millis(200), "retried with backoff");
    assert!(!client(format!("http://127.0.0.1:{port}")).ready().await, "not ready either");
}

#[tokio::test]
async fn ready_means_health_answers_200() {
    let loading = serve(Some(http("503 Service Unavailable", r#"{"error":{"message":"Loading model"}}"#))).await;
    assert!(!client(loading).ready().await, "an open port while loading is not ready");
    let ok = serve(Some(http("200 OK", r#"{"status":"ok"}"#))).await;
    assert!(client(ok).ready().await);
}
