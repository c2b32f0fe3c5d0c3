//! The console over real HTTP (reqwest), in real time: who gets in, what a session may do, how
//! bad input is refused, and that its streams follow the robot without holding it back.

use std::sync::Arc;
use std::time::Duration;

use botronka_bus::config::Seconds;
use botronka_bus::people::{PeopleChange, PeopleDesk, PeopleOutcome, PersonName};
use botronka_bus::record::channels::CameraSnapshot;
use botronka_bus::{ActorContext, Bus, Emotion, Event, Face, Screen, Source, StopReason, Trust};
use botronka_console::{ConsoleParts, Person};
use botronka_testkit::{Probe, test_bus};
use reqwest::StatusCode;
use reqwest::header::{CONTENT_TYPE, COOKIE, LOCATION, RETRY_AFTER, SET_COOKIE};
use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;

const TOKEN: &str = "0123456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef";
const FORM: &str = "application/x-www-form-urlencoded";

struct Console {
    base: String,
    bus: Bus,
    http: reqwest::Client,
    camera: broadcast::Sender<Arc<CameraSnapshot>>,
    shutdown: CancellationToken,
    _dir: tempfile::TempDir,
}

impl Drop for Console {
    fn drop(&mut self) {
        self.shutdown.cancel();
    }
}

/// A console on a free loopback port, with a people desk that answers as perception would.
async fn console() -> Console {
    let dir = tempfile::tempdir().unwrap();
    let token_file = dir.path().join("console-token");
    std::fs::write(&token_file, format!("{TOKEN}\n")).unwrap();
    let bus = test_bus();
    let (people, jobs) = PeopleDesk::channel();
    tokio::spawn(async move {
        while let Some(job) = jobs.lock().await.recv().await {
            let outcome = match job.change {
                PeopleChange::SetTrust { name, trust } => PeopleOutcome::Done { name, trust: Some(trust) },
                PeopleChange::Forget { .. } => PeopleOutcome::Refused {
                    reason:
                        "there must always be an owner, so the last owner can only be changed from the command line"
                            .into(),
                },
                PeopleChange::Register { .. } => PeopleOutcome::Refused { reason: "no unknown face in view".into() },
            };
            let _ = job.answer.send(outcome);
        }
    });
    let camera = broadcast::channel(4).0;
    let parts = ConsoleParts {
        token_file,
        people,
        list_people: Arc::new(|| {
            Ok(vec![
                Person { name: "Anna".into(), trust: Trust::Owner, photos: 5 },
                Person { name: "Bob".into(), trust: Trust::Guest, photos: 3 },
            ])
        }),
        screen_png: Arc::new(|screen| Ok(format!("PNG of {:?}", screen.emotion).into_bytes())),
        children: vec![Source::Vision, Source::Motion],
        logs: None,
        camera: Some(camera.clone()),
        snapshot_every_s: Seconds::new(1.0),
        people_timeout: Duration::from_secs(3),
        talk_timeout: Duration::from_secs(3),
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let shutdown = CancellationToken::new();
    let ctx = ActorContext::new(bus.clone(), shutdown.clone());
    tokio::spawn(async move { botronka_console::serve(ctx, listener, parts).await });
    let http = reqwest::Client::builder().redirect(reqwest::redirect::Policy::none()).build().unwrap();
    // Serving: the login page answers.
    for _ in 0..100 {
        if http.get(format!("{base}/login")).send().await.is_ok() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Console { base, bus, http, camera, shutdown, _dir: dir }
}

/// A logged-in session: its cookie and CSRF token.
struct Session {
    cookie: String,
    csrf: String,
}

impl Console {
    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn post(&self, path: &str, cookie: Option<&str>, body: String) -> reqwest::Response {
        let mut request = self.http.post(self.url(path)).header(CONTENT_TYPE, FORM).body(body);
        if let Some(cookie) = cookie {
            request = request.header(COOKIE, cookie);
        }
        request.send().await.unwrap()
    }

    async fn get(&self, path: &str, session: &Session) -> reqwest::Response {
        self.http.get(self.url(path)).header(COOKIE, &session.cookie).send().await.unwrap()
    }

    async fn login(&self) -> Session {
        let response = self.post("/login", None, format!("token={TOKEN}")).await;
        assert_eq!(response.status(), StatusCode::SEE_OTHER);
        let set_cookie = response.headers()[SET_COOKIE].to_str().unwrap().to_owned();
        let cookie = set_cookie.split(';').next().unwrap().to_owned();
        let page = self.http.get(self.url("/")).header(COOKIE, &cookie).send().await.unwrap().text().await.unwrap();
        let csrf =
            page.split("name=\"csrf\" value=\"").nth(1).and_then(|rest| rest.split('"').next()).unwrap().to_owned();
        Session { cookie, csrf }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_session_only_the_login_page_is_served() {
    let console = console().await;
    let mut probe = Probe::new(&console.bus);
    for (page, login) in [
        ("/", "/login"),
        ("/people", "/login?next=%2Fpeople"),
        ("/events", "/login?next=%2Fevents"),
        ("/live/stream", "/login"),
        ("/display.png", "/login"),
        ("/console.js", "/login"),
        ("/no-such-page", "/login"),
    ] {
        let response = console.http.get(console.url(page)).send().await.unwrap();
        assert_eq!(response.status(), StatusCode::SEE_OTHER, "{page}");
        assert_eq!(response.headers()[LOCATION], login, "a page is opened again after logging in: {page}");
    }
    let forged = "botronka_session=0000; other=1";
    let response = console.http.get(console.url("/")).header(COOKIE, forged).send().await.unwrap();
    assert_eq!(response.status(), StatusCode::SEE_OTHER, "a made-up session is none");
    for action in ["/stop", "/people/trust", "/logout"] {
        let response = console.post(action, Some(forged), "csrf=x".into()).await;
        assert_eq!(response.status(), StatusCode::UNAUTHORIZED, "{action}");
    }
    let login = console.http.get(console.url("/login")).send().await.unwrap();
    assert_eq!(login.status(), StatusCode::OK);
    assert!(login.text().await.unwrap().contains("name=\"token\""));
    let events = probe.collect_for(Duration::from_millis(300)).await;
    assert!(!events.iter().any(|e| matches!(e.event, Event::Stop { .. })), "{events:?}");
}

/// Logging in opens the page first asked for, and only ever one of the console's own pages.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn logging_in_opens_the_page_first_asked_for_and_never_another_site() {
    let console = console().await;
    let page = console.http.get(console.url("/login?next=%2Fpeople")).send().await.unwrap().text().await.unwrap();
    assert!(page.contains(r#"name="next" value="/people""#), "{page}");
    let page = console.http.get(console.url("/login?next=https://example.com/")).send().await.unwrap();
    assert!(page.text().await.unwrap().contains(r#"name="next" value="/""#), "another site is never a way back");
    let response = console.post("/login", None, format!("token={TOKEN}&next=%2Fpeople")).await;
    assert_eq!(response.status(), StatusCode::SEE_OTHER);
    assert_eq!(response.headers()[LOCATION], "/people");
    for elsewhere in ["https%3A%2F%2Fexample.com%2F", "%2F%2Fexample.com", "%2Fpeople%2F..%2Flogout"] {
        let response = console.post("/login", None, format!("token={TOKEN}&next={elsewhere}")).await;
        assert_eq!(response.status(), StatusCode::BAD_REQUEST, "{elsewhere}");
        assert!(response.headers().get(SET_COOKIE).is_none(), "no session for a bad form");
        let problem = response.text().await.unwrap();
        assert!(problem.starts_with("field \"next\":") && problem.contains("expected one of /, /camera"), "{problem}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_token_is_refused_and_five_in_a_minute_lock_logging_in() {
    let console = console().await;
    for attempt in 0..5 {
        let response = console.post("/login", None, format!("token=guess{attempt}")).await;
        assert_eq!(response.status(), StatusCode::UNAUTHORIZED);
        assert!(response.headers().get(SET_COOKIE).is_none());
        assert!(response.text().await.unwrap().contains("That is not the console"));
    }
    let response = console.post("/login", None, format!("token={TOKEN}")).await;
    assert_eq!(response.status(), StatusCode::TOO_MANY_REQUESTS, "locked, even for the right token");
    let wait: u64 = response.headers()[RETRY_AFTER].to_str().unwrap().parse().unwrap();
    assert!((1..=60).contains(&wait), "{wait}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_right_token_opens_a_session_with_an_http_only_strict_cookie_until_logout() {
    let console = console().await;
    let response = console.post("/login", None, format!("token={TOKEN}")).await;
    assert_eq!(response.status(), StatusCode::SEE_OTHER);
    assert_eq!(response.headers()[LOCATION], "/");
    let set_cookie = response.headers()[SET_COOKIE].to_str().unwrap();
    for attribute in ["botronka_session=", "HttpOnly", "SameSite=Strict", "Path=/"] {
        assert!(set_cookie.contains(attribute), "{set_cookie}");
    }
    let session = console.login().await;
    let live = console.get("/", &session).await;
    assert_eq!(live.status(), StatusCode::OK);
    let page = live.text().await.unwrap();
    assert!(page.contains("id=\"stop\"") && page.contains("STOP"), "{page}");
    assert_eq!(console.get("/console.js", &session).await.status(), StatusCode::OK);
    let logout = console.post("/logout", Some(&session.cookie), format!("csrf={}", session.csrf)).await;
    assert_eq!(logout.status(), StatusCode::SEE_OTHER);
    assert_eq!(console.get("/", &session).await.status(), StatusCode::SEE_OTHER, "logged out");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stop_needs_the_sessions_csrf_token_and_then_stops_the_robot() {
    let console = console().await;
    let session = console.login().await;
    let other = console.login().await;
    let mut probe = Probe::new(&console.bus);
    for body in [String::new(), "csrf=wrong".to_owned(), format!("csrf={}", other.csrf)] {
        let response = console.post("/stop", Some(&session.cookie), body.clone()).await;
        assert_eq!(response.status(), StatusCode::FORBIDDEN, "{body:?}");
    }
    let nothing = probe.collect_for(Duration::from_millis(200)).await;
    assert!(!nothing.iter().any(|e| matches!(e.event, Event::Stop { .. })), "{nothing:?}");
    let response = console.post("/stop", Some(&session.cookie), format!("csrf={}", session.csrf)).await;
    assert_eq!(response.status(), StatusCode::SEE_OTHER);
    let stop = probe.expect(Duration::from_secs(2), |e| matches!(e, Event::Stop { .. })).await;
    assert_eq!((stop.source, &stop.event), (Source::Console, &Event::Stop { reason: StopReason::Command }));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_is_refused_naming_the_field_and_what_was_expected() {
    let console = console().await;
    let session = console.login().await;
    let csrf = &session.csrf;
    let cases = [
        (
            format!("csrf={csrf}&name=Bob&trust=KING"),
            400,
            "field \"trust\": \"KING\" is not a trust level here: expected one of GUEST, FRIEND, OWNER",
        ),
        (format!("csrf={csrf}&name=r2d2&trust=FRIEND"), 400, "field \"name\": \"r2d2\" is not a name"),
        (format!("csrf={csrf}&trust=FRIEND"), 400, "field \"name\": missing"),
        (format!("csrf={csrf}&name=Bob&trust=FRIEND&admin=1"), 400, "field \"admin\": not a field of this form"),
        (format!("csrf={csrf}&name=Bob&name=Eve&trust=FRIEND"), 400, "field \"name\": given twice"),
        (format!("csrf={csrf}&name={}&trust=FRIEND", "a".repeat(20_000)), 413, ""),
    ];
    for (body, status, problem) in cases {
        let response = console.post("/people/trust", Some(&session.cookie), body).await;
        assert_eq!(response.status().as_u16(), status);
        let text = response.text().await.unwrap();
        assert!(text.starts_with(problem), "{text}");
    }
    let json = console
        .http
        .post(console.url("/people/trust"))
        .header(COOKIE, &session.cookie)
        .header(CONTENT_TYPE, "application/json")
        .body(format!("{{\"csrf\":\"{csrf}\",\"name\":\"Bob\",\"trust\":\"OWNER\"}}"))
        .send()
        .await
        .unwrap();
    assert_eq!(json.status(), StatusCode::UNSUPPORTED_MEDIA_TYPE);
    assert!(json.text().await.unwrap().contains("expected application/x-www-form-urlencoded"));
    let enrol_owner =
        console.post("/people/enrol", Some(&session.cookie), format!("csrf={csrf}&name=Eve&trust=OWNER")).await;
    assert_eq!(enrol_owner.status(), StatusCode::BAD_REQUEST, "an OWNER is promoted, never enrolled");
    let kind = console.get("/events?kind=nonsense", &session).await;
    assert_eq!(kind.status(), StatusCode::BAD_REQUEST);
    assert!(kind.text().await.unwrap().starts_with("field \"kind\": \"nonsense\" is not an event kind"));
}

/// Typed words go on the bus as the console's `TextTyped`, for the person chosen with their trust
/// from the database (never a trust the form names); the page shows the agent's reply in that turn.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn talk_types_as_a_known_person_or_a_guest_and_shows_the_turns_reply() {
    use botronka_bus::{Decision, Reply, Route, Speech, SpeechKind};
    let console = console().await;
    let session = console.login().await;
    let csrf = &session.csrf;
    for (body, problem) in [
        (format!("csrf={csrf}&as=guest&text=+++"), "field \"text\": \"   \" is empty: expected something to say"),
        (
            format!("csrf={csrf}&as=zed&text=hi"),
            "field \"as\": \"zed\" is nobody known: expected guest or one of [Anna, Bob]",
        ),
        (format!("csrf={csrf}&as=guest&text=hi&trust=OWNER"), "field \"trust\": not a field of this form"),
    ] {
        let response = console.post("/talk", Some(&session.cookie), body).await;
        assert_eq!(response.status(), StatusCode::BAD_REQUEST);
        let text = response.text().await.unwrap();
        assert!(text.starts_with(problem), "{text}");
    }
    // A stand-in agent answers the console's words in their turn.
    let mut typed = console.bus.subscribe("agent");
    let bus = console.bus.clone();
    tokio::spawn(async move {
        while let Some(delivery) = typed.recv().await {
            let botronka_bus::Delivery::Event(envelope) = delivery else { continue };
            let Event::TextTyped { text, person, trust } = &envelope.event else { continue };
            assert_eq!((envelope.source, person.as_deref(), *trust), (Source::Console, Some("Bob"), Trust::Guest));
            let reply = Reply {
                user_text: text.clone(),
                route: Route::Fast,
                decision: Decision::chat("Hi!"),
                allowed: true,
                refusal: None,
            };
            bus.publish_in(Source::Agent, envelope.turn, Event::ReplyDecided(reply));
            let said = Speech { text: "Hi!".into(), kind: SpeechKind::Reply };
            bus.publish_in(Source::Agent, envelope.turn, Event::Say(said));
        }
    });
    let response = console.post("/talk", Some(&session.cookie), format!("csrf={csrf}&as=bob&text=hello+there")).await;
    assert_eq!(response.status(), StatusCode::OK);
    let page = response.text().await.unwrap();
    assert!(page.contains("hello there") && page.contains(r#"<dd id="said">Hi!</dd>"#), "{page}");
    assert!(page.contains(r#"<dd id="policy">allowed</dd>"#), "{page}");
    let turns = console.get("/turns", &session).await.text().await.unwrap();
    assert!(turns.contains("hello there") && turns.contains("typed"), "{turns}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn people_are_listed_and_changed_through_the_desk_with_perceptions_answer() {
    let console = console().await;
    let session = console.login().await;
    let mut probe = Probe::new(&console.bus);
    let page = console.get("/people", &session).await.text().await.unwrap();
    assert!(page.contains("data-person=\"Anna\"") && page.contains("data-person=\"Bob\""), "{page}");
    let promoted = console
        .post("/people/trust", Some(&session.cookie), format!("csrf={}&name=bob&trust=FRIEND", session.csrf))
        .await;
    assert_eq!(promoted.status(), StatusCode::OK);
    assert!(promoted.text().await.unwrap().contains("Bob is FRIEND now."));
    let asked = probe.expect(Duration::from_secs(2), |e| matches!(e, Event::PeopleRequested(_))).await;
    let Event::PeopleRequested(request) = &asked.event else { unreachable!() };
    assert_eq!(asked.source, Source::Console);
    assert_eq!(
        request.change,
        PeopleChange::SetTrust { name: PersonName::parse("Bob").unwrap(), trust: Trust::Friend }
    );
    let forget =
        console.post("/people/forget", Some(&session.cookie), format!("csrf={}&name=Anna", session.csrf)).await;
    assert_eq!(forget.status(), StatusCode::CONFLICT);
    assert!(forget.text().await.unwrap().contains("Not done: there must always be an owner"));
}

/// Reads a server-sent event stream until a chunk has `wanted` in it.
async fn read_until(response: &mut reqwest::Response, wanted: &str) -> String {
    let mut seen = String::new();
    tokio::time::timeout(Duration::from_secs(5), async {
        while let Some(chunk) = response.chunk().await.unwrap() {
            seen.push_str(&String::from_utf8_lossy(&chunk));
            if seen.contains(wanted) {
                return;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("no {wanted:?} in the stream: {seen}"));
    seen
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_live_stream_and_the_panel_follow_the_robot() {
    let console = console().await;
    let session = console.login().await;
    assert_eq!(console.get("/display.png", &session).await.status(), StatusCode::NOT_FOUND, "nothing shown yet");
    let mut live = console.get("/live/stream", &session).await;
    assert_eq!(live.headers()[CONTENT_TYPE], "text/event-stream");
    read_until(&mut live, "event: live").await;
    let screen = Screen { emotion: Emotion::Greeting, subtitle: "HI ANNA".into(), mic_on: true };
    console.bus.publish(Source::Display, Event::ScreenShown(screen));
    console.bus.publish(Source::Motion, Event::MotionChanged { moving: true });
    let seen = read_until(&mut live, "\"moving\":true").await;
    assert!(seen.contains("\"emotion\":\"GREETING\""), "{seen}");
    let png = console.get("/display.png", &session).await;
    assert_eq!(png.headers()[CONTENT_TYPE], "image/png");
    assert_eq!(png.text().await.unwrap(), "PNG of Greeting", "the panel's own renderer draws it");
    let mut events = console.get("/events/stream?kind=stop", &session).await;
    console.bus.publish(Source::Motion, Event::MotionChanged { moving: false });
    console.bus.publish(Source::Console, Event::Stop { reason: StopReason::Command });
    let seen = read_until(&mut events, "\"stop\"").await;
    assert!(!seen.contains("motion_changed"), "only the kind asked for: {seen}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_camera_is_watched_only_while_its_page_asks_and_shows_the_faces() {
    let console = console().await;
    let session = console.login().await;
    assert_eq!(console.camera.receiver_count(), 0, "nobody looks: no snapshots");
    let page = console.get("/camera", &session).await.text().await.unwrap();
    assert!(page.contains("Camera snapshots are on"), "{page}");
    let latest = console.get("/camera/latest.json", &session).await.text().await.unwrap();
    assert_eq!(latest, "{\"snapshot\":null}");
    let subscribed = async {
        while console.camera.receiver_count() == 0 {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    };
    tokio::time::timeout(Duration::from_secs(3), subscribed).await.expect("subscribed once asked");
    let face = Face { bbox: [10, 20, 30, 40], name: Some("Anna".into()), trust: Trust::Owner, distance: Some(0.2) };
    let snapshot =
        CameraSnapshot { mono_us: 7, jpeg: vec![0xff, 0xd8, 0xff], width: 640, height: 480, faces: vec![face] };
    console.camera.send(Arc::new(snapshot)).unwrap();
    let shown = async {
        loop {
            let latest = console.get("/camera/latest.json", &session).await.text().await.unwrap();
            if latest.contains("\"snapshot\":7") {
                return latest;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    };
    let latest = tokio::time::timeout(Duration::from_secs(3), shown).await.expect("the snapshot is shown");
    assert!(latest.contains("\"name\":\"Anna\"") && latest.contains("\"trust\":\"OWNER\""), "{latest}");
    let jpeg = console.get("/camera/latest.jpg", &session).await;
    assert_eq!(jpeg.headers()[CONTENT_TYPE], "image/jpeg");
    // Nobody asks any more: the console lets go of the camera.
    let released = async {
        while console.camera.receiver_count() > 0 {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    };
    tokio::time::timeout(Duration::from_secs(6), released).await.expect("released");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fifty_stalled_streams_never_hold_back_the_bus_and_a_new_browser_is_served() {
    let console = console().await;
    let session = console.login().await;
    let mut stalled = Vec::new();
    for n in 0..50 {
        let path = if n % 2 == 0 { "/live/stream" } else { "/events/stream" };
        stalled.push(console.get(path, &session).await);
    }
    // Publishing never waits for a browser (were it to, this would never end).
    for n in 0..20_000_u32 {
        let screen = Screen { emotion: Emotion::Happy, subtitle: format!("{n}"), mic_on: n % 2 == 0 };
        console.bus.publish(Source::Display, Event::ScreenShown(screen));
    }
    let mut fresh = console.get("/live/stream", &session).await;
    read_until(&mut fresh, "\"subtitle\":\"19999\"").await;
    assert_eq!(console.get("/", &session).await.status(), StatusCode::OK);
    drop(stalled);
}
