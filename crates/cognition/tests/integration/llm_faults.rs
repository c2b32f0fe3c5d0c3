//! Fault injection for the llama-server client, with a tiny loopback server that misbehaves on
//! purpose: what the real server cannot do on demand (garbage, hangs, errors, being absent).
//! Real time, short timeouts; the real server is tested in `llm_server.rs`.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use botronka_cognition::llm::{LlamaServer, Llm, LlmDecision, LlmFailure, LlmRequest, LlmSettings};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;

/// Serves every connection with `respond` (or holds it open when `None`); returns the base URL.
async fn serve(respond: Option<String>) -> String {
    serve_recording(respond).await.0
}

/// [`serve`], keeping each request as it arrived.
async fn serve_recording(respond: Option<String>) -> (String, Arc<Mutex<Vec<String>>>) {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("loopback port");
    let url = format!("http://{}", listener.local_addr().expect("address"));
    let requests = Arc::new(Mutex::new(Vec::new()));
    let kept = Arc::clone(&requests);
    tokio::spawn(async move {
        loop {
            let Ok((mut socket, _)) = listener.accept().await else { return };
            let (respond, kept) = (respond.clone(), Arc::clone(&kept));
            tokio::spawn(async move {
                let mut request = vec![0; 65536];
                let read = socket.read(&mut request).await.unwrap_or(0);
                kept.lock().expect("requests").push(String::from_utf8_lossy(&request[..read]).into_owned());
                match respond {
                    Some(response) => {
                        let _ = socket.write_all(response.as_bytes()).await;
                    }
                    None => tokio::time::sleep(Duration::from_secs(30)).await,
                }
            });
        }
    });
    (url, requests)
}

fn http(status: &str, body: &str) -> String {
    format!(
        "HTTP/1.1 {status}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
        body.len()
    )
}

fn client(url: String) -> LlamaServer {
    LlamaServer::new(settings(url)).expect("client")
}

fn settings(url: String) -> LlmSettings {
    LlmSettings {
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
        stream: true,
    }
}

async fn ask(url: String) -> Result<LlmDecision, LlmFailure> {
    streamed(url).await.0
}

/// The decision, and the sentences streamed before it.
async fn streamed(url: String) -> (Result<LlmDecision, LlmFailure>, Vec<String>) {
    let (sentences, mut said) = tokio::sync::mpsc::unbounded_channel();
    let request = LlmRequest { utterance: "tell me a joke".into(), history: Vec::new() };
    let decision = client(url).decide(&request, &sentences).await;
    let mut early = Vec::new();
    while let Ok(sentence) = said.try_recv() {
        early.push(sentence);
    }
    (decision, early)
}

/// A server-sent event stream of `pieces` of the message, ended by `[DONE]` unless `broken`.
fn sse(pieces: &[&str], broken: bool) -> String {
    let mut body = String::new();
    for piece in pieces {
        let event = serde_json::json!({ "choices": [{ "delta": { "content": piece }, "finish_reason": null }] });
        body.push_str(&format!("data: {event}\n\n"));
    }
    if !broken {
        let end = serde_json::json!({ "choices": [{ "delta": {}, "finish_reason": "stop" }] });
        body.push_str(&format!("data: {end}\n\ndata: [DONE]\n\n"));
    }
    format!("HTTP/1.1 200 OK\r\ncontent-type: text/event-stream\r\nconnection: close\r\n\r\n{body}")
}

const PIECES: [&str; 6] = [
    r#"{"requires_trust": 0, "type": "#,
    r#""chat", "command": null, "#,
    r#""speak": "A ladybug "#,
    "walks in. She ",
    "orders. The bar",
    r#" laughs."}"#,
];

#[tokio::test]
async fn a_streamed_chat_reply_is_said_sentence_by_sentence_and_comes_whole_at_the_end() {
    let (decision, early) = streamed(serve(Some(sse(&PIECES, false))).await).await;
    assert_eq!(early, ["A ladybug walks in. ", "She orders. "]);
    assert_eq!(decision.expect("decision").speak, "A ladybug walks in. She orders. The bar laughs.");
}

#[tokio::test]
async fn a_stream_that_breaks_off_has_said_its_whole_sentences_and_is_a_failure() {
    let (decision, early) = streamed(serve(Some(sse(&PIECES[..5], true))).await).await;
    assert_eq!(early, ["A ladybug walks in. ", "She orders. "], "said up to the last whole sentence");
    assert!(matches!(decision, Err(LlmFailure::Malformed(_))), "{decision:?}: the usual fallback follows");
}

#[tokio::test]
async fn a_streamed_command_says_nothing_before_it_is_judged() {
    let pieces =
        [r#"{"requires_trust": 2, "type": "command", "command": "move forward", "#, r#""speak": "Moving. Now. Yes."}"#];
    let (decision, early) = streamed(serve(Some(sse(&pieces, false))).await).await;
    assert!(early.is_empty(), "{early:?}");
    assert_eq!(decision.expect("decision").command.as_deref(), Some("move forward"));
}

#[tokio::test]
async fn with_streaming_off_the_whole_reply_is_asked_for_and_nothing_is_said_before_it() {
    let reply = r#"{"type":"chat","speak":"A ladybug walks in. She orders.","command":null,"requires_trust":0}"#;
    let (url, requests) = serve_recording(Some(completion(reply, "stop"))).await;
    let client = LlamaServer::new(LlmSettings { stream: false, ..settings(url) }).expect("client");
    let (sentences, mut said) = tokio::sync::mpsc::unbounded_channel();
    let request = LlmRequest { utterance: "tell me a joke".into(), history: Vec::new() };
    let decision = client.decide(&request, &sentences).await.expect("decision");
    assert_eq!(decision.speak, "A ladybug walks in. She orders.");
    assert!(said.try_recv().is_err(), "nothing said before the decision");
    let requests = requests.lock().expect("requests");
    assert!(!requests[0].contains(r#""stream""#), "{}", requests[0]);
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

/// Answers every request with a 200 whose body never ends: 8 KiB at a time, or a byte per `drip`.
async fn serve_endless(drip: Option<Duration>) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("loopback port");
    let url = format!("http://{}", listener.local_addr().expect("address"));
    tokio::spawn(async move {
        loop {
            let Ok((mut socket, _)) = listener.accept().await else { return };
            tokio::spawn(async move {
                let mut request = vec![0; 65536];
                let _ = socket.read(&mut request).await;
                let head = "HTTP/1.1 200 OK\r\ncontent-type: application/json\r\nconnection: close\r\n\r\n";
                if socket.write_all(head.as_bytes()).await.is_err() {
                    return;
                }
                loop {
                    let written = match drip {
                        Some(pause) => {
                            tokio::time::sleep(pause).await;
                            socket.write_all(b" ").await
                        }
                        None => socket.write_all(&[b'x'; 8192]).await,
                    };
                    if written.is_err() {
                        return;
                    }
                }
            });
        }
    });
    url
}

#[tokio::test]
async fn an_endless_reply_is_cut_at_its_size_limit_streamed_or_not() {
    let failure = ask(serve_endless(None).await).await.expect_err("endless");
    assert_eq!(failure, LlmFailure::TooLarge { limit: botronka_cognition::llm::MAX_STREAM_BYTES });
    let whole = LlamaServer::new(LlmSettings { stream: false, ..settings(serve_endless(None).await) }).expect("client");
    let (sentences, _said) = tokio::sync::mpsc::unbounded_channel();
    let request = LlmRequest { utterance: "tell me a joke".into(), history: Vec::new() };
    let failure = whole.decide(&request, &sentences).await.expect_err("endless");
    assert_eq!(failure, LlmFailure::TooLarge { limit: botronka_cognition::llm::MAX_REPLY_BYTES });
    assert_eq!(failure.to_string(), "llama-server sent more than 65536 bytes; a decision is far smaller");
}

#[tokio::test]
async fn a_reply_that_drips_forever_ends_at_the_request_timeout() {
    let started = tokio::time::Instant::now();
    let failure = ask(serve_endless(Some(Duration::from_millis(50))).await).await.expect_err("never complete");
    assert!(!matches!(failure, LlmFailure::TooLarge { .. }), "{failure}");
    // 800 ms per try, three tries and their backoff: far from the minutes an unbounded read took.
    assert!(started.elapsed() < Duration::from_secs(10), "{:?}: {failure}", started.elapsed());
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
async fn a_server_that_never_accepts_is_retried_then_reported_unreachable() {
    // A listener that never accepts, its accept queue filled: the kernel drops every further
    // handshake, so no connection is made, as with a server too busy to accept. The queue is filled
    // until a connection is not made (how many fit depends on the kernel).
    let socket = tokio::net::TcpSocket::new_v4().expect("socket");
    socket.bind("127.0.0.1:0".parse().expect("address")).expect("loopback port");
    let listener = socket.listen(1).expect("listens");
    let address = listener.local_addr().expect("address");
    let mut queued = Vec::new();
    while let Ok(stream) = std::net::TcpStream::connect_timeout(&address, Duration::from_millis(200)) {
        queued.push(stream);
        assert!(queued.len() < 64, "the accept queue never filled");
    }
    let started = tokio::time::Instant::now();
    let failure = ask(format!("http://{address}")).await.expect_err("never accepted");
    // Before, a connect timeout counted as a slow answer: not retried, and named the request timeout.
    assert!(matches!(failure, LlmFailure::Unreachable { .. }), "{failure}");
    let tries = settings(String::new()).retries + 1;
    assert!(started.elapsed() >= settings(String::new()).connect_timeout * tries, "{:?}: retried", started.elapsed());
}

#[tokio::test]
async fn ready_means_health_answers_200() {
    let loading = serve(Some(http("503 Service Unavailable", r#"{"error":{"message":"Loading model"}}"#))).await;
    assert!(!client(loading).ready().await, "an open port while loading is not ready");
    let ok = serve(Some(http("200 OK", r#"{"status":"ok"}"#))).await;
    assert!(client(ok).ready().await);
}
