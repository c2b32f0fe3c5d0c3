//! The live view's server against a WebSocket client: it binds again after a restart, a port in use
//! is an error naming it, and a client that stops reading never holds back the bus.

use std::time::Duration;

use botronka_bus::record::channels::{Feeds, RANGE_TOPIC, RangeView};
use botronka_bus::{ActorContext, Bus, Event, RangeReading, RuntimeState, Source};
use botronka_foxglove::{FoxgloveConfig, LiveViewError};
use futures_util::{SinkExt as _, StreamExt as _};
use tokio_tungstenite::tungstenite::{Message, client::IntoClientRequest as _, http::HeaderValue};
use tokio_util::sync::CancellationToken;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|free| free.local_addr()).expect("a free port").port()
}

/// The live view serving on `port`: its bus, its shutdown and its task.
struct Serving {
    bus: Bus,
    shutdown: CancellationToken,
    task: tokio::task::JoinHandle<Result<(), LiveViewError>>,
}

fn serve(port: u16) -> Serving {
    let bus = Bus::new(64, RuntimeState::default());
    let shutdown = CancellationToken::new();
    let ctx = ActorContext::new(bus.clone(), shutdown.clone());
    let config = FoxgloveConfig { enabled: true, bind: "127.0.0.1".into(), port, client_backlog: 16 };
    let feeds = Feeds { views: vec![Box::new(RangeView)], ..Feeds::default() };
    let task = tokio::spawn(async move { botronka_foxglove::run(ctx, &config, feeds).await });
    Serving { bus, shutdown, task }
}

type Socket = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Connects as a Foxglove client once the server listens, and subscribes to `topic`.
async fn subscribe(port: u16, topic: &str) -> Socket {
    let mut request = format!("ws://127.0.0.1:{port}").into_client_request().expect("a request");
    request.headers_mut().insert("sec-websocket-protocol", HeaderValue::from_static("foxglove.sdk.v1"));
    let mut socket = loop {
        match tokio_tungstenite::connect_async(request.clone()).await {
            Ok((socket, _)) => break socket,
            Err(_) => tokio::time::sleep(Duration::from_millis(20)).await,
        }
    };
    while let Some(Ok(frame)) = socket.next().await {
        let Message::Text(text) = frame else { continue };
        let message: serde_json::Value = serde_json::from_str(&text).expect("JSON");
        if message["op"] != "advertise" {
            continue;
        }
        let channels = message["channels"].as_array().expect("channels");
        let channel = channels.iter().find(|channel| channel["topic"] == topic).expect("the topic is advertised");
        let subscribe =
            serde_json::json!({ "op": "subscribe", "subscriptions": [{ "id": 1, "channelId": channel["id"] }] });
        socket.send(Message::Text(subscribe.to_string().into())).await.expect("subscribed");
        return socket;
    }
    panic!("the server closed before advertising");
}

/// The payload of the next message the server sends, publishing `event` until one comes (the
/// subscription takes effect a moment after it is sent).
async fn receive_publishing(bus: &Bus, event: Event, socket: &mut Socket) -> serde_json::Value {
    loop {
        bus.publish(Source::Range, event.clone());
        let next = tokio::time::timeout(Duration::from_millis(200), async {
            while let Some(Ok(frame)) = socket.next().await {
                if let Message::Binary(data) = frame
                    && data.first() == Some(&1)
                {
                    return serde_json::from_slice::<serde_json::Value>(&data[13..]).expect("a JSON payload");
                }
            }
            panic!("the server closed");
        });
        if let Ok(message) = next.await {
            return message;
        }
    }
}

fn reading(cm: f32) -> Event {
    Event::DistanceMeasured { reading: RangeReading::Measured { cm } }
}

#[tokio::test]
async fn a_client_gets_the_range_and_a_restarted_view_serves_on_its_port_again() {
    let port = free_port();
    for cm in [42.0, 43.0] {
        let Serving { bus, shutdown, task } = serve(port);
        let mut socket = subscribe(port, RANGE_TOPIC).await;
        let message = receive_publishing(&bus, reading(cm), &mut socket).await;
        assert_eq!(message["cm"].as_f64(), Some(f64::from(cm)), "{message}");
        assert_eq!(message["status"], "measured");
        shutdown.cancel();
        task.await.expect("joined").expect("ends cleanly at shutdown");
    }
}

#[tokio::test]
async fn a_port_in_use_is_an_error_that_names_it() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("a port");
    let port = taken.local_addr().expect("its address").port();
    let error = serve(port).task.await.expect("joined").expect_err("the port is taken").to_string();
    assert!(error.starts_with(&format!("cannot serve the live Foxglove view on 127.0.0.1:{port}: ")), "{error}");
}

/// A client that subscribes and then never reads: the bus's publishers go on at their pace (the
/// view falls behind at worst, and its client's queue drops what it cannot take), and a second
/// client is served.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_stops_reading_never_holds_back_the_bus() {
    let port = free_port();
    let Serving { bus, shutdown, task } = serve(port);
    let _stalled = subscribe(port, RANGE_TOPIC).await;
    let published = tokio::time::timeout(Duration::from_secs(60), async {
        for at in 0..20_000_u16 {
            bus.publish(Source::Range, reading(f32::from(at % 300)));
            if at % 256 == 0 {
                tokio::task::yield_now().await;
            }
        }
    })
    .await;
    assert!(published.is_ok(), "publishing 20 000 readings never finished");
    assert!(!task.is_finished(), "the live view is still serving");
    // The view may still be working off the backlog: the fresh client is served the new reading
    // (400 cm, never among the 20 000) once it is through.
    let mut fresh = subscribe(port, RANGE_TOPIC).await;
    let served = tokio::time::timeout(Duration::from_secs(60), async {
        while receive_publishing(&bus, reading(400.0), &mut fresh).await["cm"].as_f64() != Some(400.0) {}
    })
    .await;
    assert!(served.is_ok(), "a second client is served what is published now");
    shutdown.cancel();
    task.await.expect("joined").expect("ends cleanly");
}
