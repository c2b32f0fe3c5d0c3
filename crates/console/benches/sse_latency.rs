//! Event-to-browser latency with fifty browsers on the Events stream: each event published on
//! the bus, timed until each of the fifty server-sent-event streams (real sockets, reqwest
//! clients) has delivered it. Prints median and p99 over every delivery.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use botronka_bus::config::Seconds;
use botronka_bus::people::PeopleDesk;
use botronka_bus::{ActorContext, Bus, Event, RuntimeState, Source, Speech, SpeechKind};
use botronka_console::ConsoleParts;
use tokio_util::sync::CancellationToken;

const BROWSERS: usize = 50;
const EVENTS: usize = 100;
const TOKEN: &str = "5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e";

/// The probe numbers in the complete lines of `buffer`, which keeps the incomplete rest.
fn probes(buffer: &mut String) -> Vec<usize> {
    let mut seen = Vec::new();
    while let Some(end) = buffer.find('\n') {
        let line: String = buffer.drain(..=end).collect();
        if let Some(at) = line.find("probe-") {
            let digits: String = line[at + 6..].chars().take_while(char::is_ascii_digit).collect();
            seen.extend(digits.parse::<usize>());
        }
    }
    seen
}

#[allow(clippy::disallowed_methods, clippy::print_stdout)] // a benchmark times and prints
fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let mut latencies: Vec<Duration> = runtime.block_on(async {
        let dir = tempfile::tempdir().expect("temp dir");
        let token_file = dir.path().join("console-token");
        std::fs::write(&token_file, format!("{TOKEN}\n")).expect("token");
        let bus = Bus::new(4096, RuntimeState::default());
        let parts = ConsoleParts {
            token_file,
            people: PeopleDesk::channel().0,
            list_people: Arc::new(|| Ok(Vec::new())),
            screen_png: Arc::new(|_| Ok(Vec::new())),
            children: Vec::new(),
            logs: None,
            camera: None,
            snapshot_every_s: Seconds::new(0.0),
            people_timeout: Duration::from_secs(1),
            talk_timeout: Duration::from_secs(1),
        };
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("a port");
        let base = format!("http://{}", listener.local_addr().expect("bound"));
        let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
        tokio::spawn(async move { botronka_console::serve(ctx, listener, parts).await });
        let http = reqwest::Client::builder().redirect(reqwest::redirect::Policy::none()).build().expect("client");
        let login = loop {
            let sent = http
                .post(format!("{base}/login"))
                .header("content-type", "application/x-www-form-urlencoded")
                .body(format!("token={TOKEN}"))
                .send()
                .await;
            if let Ok(response) = sent {
                break response;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        let cookie =
            login.headers()["set-cookie"].to_str().expect("text").split(';').next().expect("cookie").to_owned();
        let mut browsers = Vec::new();
        for _ in 0..BROWSERS {
            let mut stream = http
                .get(format!("{base}/events/stream"))
                .header("cookie", &cookie)
                .send()
                .await
                .expect("the Events stream");
            browsers.push(tokio::spawn(async move {
                let (mut buffer, mut received) = (String::new(), vec![None; EVENTS]);
                while received.iter().any(Option::is_none) {
                    let Ok(Ok(Some(chunk))) = tokio::time::timeout(Duration::from_secs(10), stream.chunk()).await
                    else {
                        break;
                    };
                    let now = Instant::now();
                    buffer.push_str(&String::from_utf8_lossy(&chunk));
                    for probe in probes(&mut buffer) {
                        if let Some(slot) = received.get_mut(probe) {
                            slot.get_or_insert(now);
                        }
                    }
                }
                received
            }));
        }
        let published = Arc::new(Mutex::new(Vec::with_capacity(EVENTS)));
        for n in 0..EVENTS {
            tokio::time::sleep(Duration::from_millis(10)).await;
            published.lock().expect("not poisoned").push(Instant::now());
            let speech = Speech { text: format!("probe-{n}"), kind: SpeechKind::Reply };
            bus.publish(Source::Agent, Event::Say(speech));
        }
        let published = published.lock().expect("not poisoned").clone();
        let mut latencies = Vec::new();
        for browser in browsers {
            let received = browser.await.expect("a browser");
            for (n, at) in received.into_iter().enumerate() {
                let at = at.unwrap_or_else(|| panic!("a browser never received event {n}"));
                latencies.push(at - published[n]);
            }
        }
        latencies
    });
    latencies.sort();
    let percentile = |p: f64| latencies[((latencies.len() as f64 - 1.0) * p).round() as usize];
    println!(
        "console/event to {BROWSERS} SSE browsers: median {:.2} ms, p99 {:.2} ms, max {:.2} ms over {} deliveries",
        percentile(0.5).as_secs_f64() * 1e3,
        percentile(0.99).as_secs_f64() * 1e3,
        latencies[latencies.len() - 1].as_secs_f64() * 1e3,
        latencies.len()
    );
}
