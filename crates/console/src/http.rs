//! The console's routes: the login page open to all, everything else behind a session, every
//! state-changing form behind its CSRF token, bodies bounded.

use std::sync::Arc;

use axum::Router;
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Redirect, Response};
use axum::routing::{get, post};
use botronka_bus::people::{PeopleChange, PeopleOutcome};
use botronka_bus::{Event, PeopleRequest, Source, StopReason, Trust};
use futures_util::{Stream, StreamExt as _, stream};
use maud::Markup;
use tokio::sync::broadcast;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

use crate::auth::{SESSION_COOKIE, random_token, same_secret};
use crate::forms::{Form, FormError};
use crate::{CAMERA_INTEREST, Console, Line, Person, lock, pages, talk};

/// Bodies larger than this are refused (413): every form is a few fields.
const BODY_LIMIT: usize = 8 * 1024;

#[derive(Clone)]
struct App {
    console: Arc<Console>,
    shutdown: CancellationToken,
}

/// The session a request came with (put there by [`require_session`]).
#[derive(Clone, Debug)]
struct LoggedIn {
    id: String,
    csrf: String,
}

pub(crate) fn router(console: Arc<Console>, shutdown: CancellationToken) -> Router {
    let app = App { console, shutdown };
    let guarded = Router::new()
        .route("/", get(live_page))
        .route("/live/stream", get(live_stream))
        .route("/display.png", get(display_png))
        .route("/stop", post(stop))
        .route("/people", get(people_page))
        .route("/people/trust", post(set_trust))
        .route("/people/forget", post(forget))
        .route("/people/enrol", post(enrol))
        .route("/talk", get(talk_page).post(talk))
        .route("/turns", get(turns_page))
        .route("/camera", get(camera_page))
        .route("/camera/latest.json", get(camera_json))
        .route("/camera/latest.jpg", get(camera_jpg))
        .route("/events", get(events_page))
        .route("/events/stream", get(events_stream))
        .route("/logs", get(logs_page))
        .route("/logs/stream", get(logs_stream))
        .route("/logout", post(logout))
        .route("/console.js", get(script))
        .route_layer(middleware::from_fn_with_state(app.clone(), require_session));
    Router::new()
        .route("/login", get(login_page).post(login))
        .merge(guarded)
        .fallback(not_found)
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
        .with_state(app)
}

/// The session id in the request's cookies.
fn session_id(headers: &HeaderMap) -> Option<&str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|value| value.to_str().ok())
        .flat_map(|cookies| cookies.split(';'))
        .find_map(|cookie| cookie.trim().strip_prefix(SESSION_COOKIE)?.strip_prefix('='))
}

fn logged_in(console: &Console, headers: &HeaderMap) -> Option<LoggedIn> {
    let id = session_id(headers)?;
    let session = lock(&console.sessions).touch(id, Instant::now())?;
    Some(LoggedIn { id: id.to_owned(), csrf: session.csrf })
}

/// Without a session a page is the login page, anything else a 401.
async fn require_session(State(app): State<App>, mut request: Request, next: Next) -> Response {
    match logged_in(&app.console, request.headers()) {
        Some(session) => {
            request.extensions_mut().insert(session);
            next.run(request).await
        }
        None if request.method() == axum::http::Method::GET => to_login(request.uri().path()),
        None => (StatusCode::UNAUTHORIZED, "log in first").into_response(),
    }
}

async fn not_found(State(app): State<App>, headers: HeaderMap) -> Response {
    match logged_in(&app.console, &headers) {
        Some(_) => (StatusCode::NOT_FOUND, "no such page").into_response(),
        None => Redirect::to("/login").into_response(),
    }
}

/// To the login page, which sends the browser back to `path` if it is a page.
fn to_login(path: &str) -> Response {
    match pages::page_path(path) {
        Some(page) if page != "/" => {
            let query: String = form_urlencoded::Serializer::new(String::new()).append_pair("next", page).finish();
            Redirect::to(&format!("/login?{query}")).into_response()
        }
        _ => Redirect::to("/login").into_response(),
    }
}

#[derive(Debug, serde::Deserialize)]
struct LoginQuery {
    next: Option<String>,
}

async fn login_page(Query(query): Query<LoginQuery>) -> Markup {
    pages::login(None, query.next.as_deref().and_then(pages::page_path).unwrap_or("/"))
}

async fn login(State(app): State<App>, headers: HeaderMap, body: Bytes) -> Response {
    let console = &app.console;
    if let Some(wait) = lock(&console.logins).locked_for(Instant::now()) {
        let seconds = wait.as_secs().max(1);
        let mut response =
            (StatusCode::TOO_MANY_REQUESTS, pages::login(Some("Too many wrong tokens: wait a minute."), "/"))
                .into_response();
        response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(seconds));
        return response;
    }
    let (token, back_to) = match form(&headers, &body, &["token", "next"]).and_then(|form| {
        let token = form.text("token").map_err(bad_form)?.to_owned();
        Ok((token, back_to(&form).map_err(bad_form)?))
    }) {
        Ok(read) => read,
        Err(response) => return response,
    };
    if !same_secret(token.trim(), &console.token) {
        lock(&console.logins).failed(Instant::now());
        tracing::warn!("console: a login with a wrong token");
        let page = pages::login(Some("That is not the console's token."), back_to);
        return (StatusCode::UNAUTHORIZED, page).into_response();
    }
    let (Ok(id), Ok(csrf)) = (random_token(), random_token()) else {
        return (StatusCode::INTERNAL_SERVER_ERROR, "no random numbers for a session").into_response();
    };
    lock(&console.sessions).open(id.clone(), csrf, Instant::now());
    tracing::info!("console: logged in");
    let cookie = format!("{SESSION_COOKIE}={id}; HttpOnly; SameSite=Strict; Path=/");
    let mut response = Redirect::to(back_to).into_response();
    if let Ok(cookie) = HeaderValue::from_str(&cookie) {
        response.headers_mut().insert(header::SET_COOKIE, cookie);
    }
    response
}

/// The page a login form sends the browser to: its `next`, one of the pages, else Live.
fn back_to(form: &Form) -> Result<&'static str, FormError> {
    match form.optional("next") {
        None => Ok("/"),
        Some(next) => pages::page_path(next).ok_or_else(|| FormError {
            field: "next".into(),
            problem: format!(
                "{next:?} is not a page of the console: expected one of {}",
                pages::PAGES.map(|(path, _)| path).join(", ")
            ),
        }),
    }
}

/// The form in `body`, with only `fields` (and `csrf` for a session's forms); 415 or 400 otherwise.
fn form(headers: &HeaderMap, body: &[u8], fields: &[&str]) -> Result<Form, Response> {
    let content_type = headers.get(header::CONTENT_TYPE).and_then(|value| value.to_str().ok()).unwrap_or("");
    if !content_type.starts_with("application/x-www-form-urlencoded") {
        let problem = format!("the body is {content_type:?}: expected application/x-www-form-urlencoded");
        return Err((StatusCode::UNSUPPORTED_MEDIA_TYPE, problem).into_response());
    }
    Form::parse(body, fields).map_err(bad_form)
}

fn bad_form(error: FormError) -> Response {
    (StatusCode::BAD_REQUEST, error.to_string()).into_response()
}

/// A session's form: `fields` plus a `csrf` that matches the session's.
fn checked_form(session: &LoggedIn, headers: &HeaderMap, body: &[u8], fields: &[&str]) -> Result<Form, Response> {
    let allowed: Vec<&str> = fields.iter().copied().chain(["csrf"]).collect();
    let form = form(headers, body, &allowed)?;
    match form.text("csrf") {
        Ok(csrf) if same_secret(csrf, &session.csrf) => Ok(form),
        _ => Err((StatusCode::FORBIDDEN, "the form's CSRF token is missing or wrong: reload the page").into_response()),
    }
}

async fn logout(
    State(app): State<App>,
    axum::Extension(session): axum::Extension<LoggedIn>,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    if let Err(response) = checked_form(&session, &headers, &body, &[]) {
        return response;
    }
    lock(&app.console.sessions).close(&session.id);
    let mut response = Redirect::to("/login").into_response();
    let expired = format!("{SESSION_COOKIE}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0");
    if let Ok(cookie) = HeaderValue::from_str(&expired) {
        response.headers_mut().insert(header::SET_COOKIE, cookie);
    }
    response
}

async fn live_page(State(app): State<App>, axum::Extension(session): axum::Extension<LoggedIn>) -> Markup {
    pages::live(&session.csrf, &app.console.live_now())
}

/// The Live view now and at every change; a browser that falls behind gets the newest.
async fn live_stream(State(app): State<App>) -> Sse<impl Stream<Item = Result<SseEvent, std::convert::Infallible>>> {
    let mut views = app.console.live.subscribe();
    app.console.refresh_live();
    views.mark_changed();
    let updates = stream::unfold(views, |mut views| async move {
        views.changed().await.ok()?;
        let view = Arc::clone(&views.borrow_and_update());
        let event = SseEvent::default().event("live").json_data(&*view).unwrap_or_default();
        Some((Ok(event), views))
    });
    sse(updates, app.shutdown.clone())
}

fn sse<S>(events: S, shutdown: CancellationToken) -> Sse<impl Stream<Item = Result<SseEvent, std::convert::Infallible>>>
where
    S: Stream<Item = Result<SseEvent, std::convert::Infallible>> + Send + 'static,
{
    Sse::new(events.take_until(shutdown.cancelled_owned())).keep_alive(KeepAlive::default())
}

/// The OLED's frame, exactly as the panel shows it.
async fn display_png(State(app): State<App>) -> Response {
    let console = &app.console;
    let Some((seq, screen)) = lock(&console.seen).screen.clone() else {
        return (StatusCode::NOT_FOUND, "the display has shown nothing yet").into_response();
    };
    let cached = lock(&console.drawn).as_ref().filter(|(drawn, _)| *drawn == seq).map(|(_, png)| Arc::clone(png));
    let png = match cached {
        Some(png) => png,
        None => match (console.parts.screen_png)(&screen) {
            Ok(png) => {
                let png = Arc::new(png);
                *lock(&console.drawn) = Some((seq, Arc::clone(&png)));
                png
            }
            Err(error) => return (StatusCode::INTERNAL_SERVER_ERROR, error).into_response(),
        },
    };
    ([(header::CONTENT_TYPE, "image/png"), (header::CACHE_CONTROL, "no-store")], png.to_vec()).into_response()
}

/// STOP: the same `Stop` a spoken "stop" is, from anyone logged in.
async fn stop(
    State(app): State<App>,
    axum::Extension(session): axum::Extension<LoggedIn>,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    if let Err(response) = checked_form(&session, &headers, &body, &[]) {
        return response;
    }
    app.console.bus.publish(Source::Console, Event::Stop { reason: StopReason::Command });
    tracing::info!("console: STOP");
    Redirect::to("/").into_response()
}

async fn people_page(State(app): State<App>, axum::Extension(session): axum::Extension<LoggedIn>) -> Response {
    people(&app, &session, StatusCode::OK, None)
}

fn people(app: &App, session: &LoggedIn, status: StatusCode, notice: Option<String>) -> Response {
    let listed = (app.console.parts.list_people)();
    let in_view = app.console.bus.snapshot();
    (status, pages::people(&session.csrf, listed, &in_view, notice.as_deref())).into_response()
}

/// Trust levels a person may be given from the console (forgetting takes them to none).
const SETTABLE: [Trust; 3] = [Trust::Guest, Trust::Friend, Trust::Owner];
/// Trust levels a newcomer may be enrolled with (an OWNER is promoted, never enrolled).
const ENROLLABLE: [Trust; 2] = [Trust::Guest, Trust::Friend];

async fn set_trust(
    State(app): State<App>,
    axum::Extension(session): axum::Extension<LoggedIn>,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    change_people(&app, &session, &headers, &body, &["name", "trust"], |form| {
        Ok(PeopleChange::SetTrust { name: form.name("name")?, trust: form.trust("trust", &SETTABLE)? })
    })
    .await
}

async fn forget(
    State(app): State<App>,
    axum::Extension(session): axum::Extension<LoggedIn>,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    change_people(&app, &session, &headers, &body, &["name"], |form| {
        Ok(PeopleChange::Forget { name: form.name("name")? })
    })
    .await
}

async fn enrol(
    State(app): State<App>,
    axum::Extension(session): axum::Extension<LoggedIn>,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    change_people(&app, &session, &headers, &body, &["name", "trust"], |form| {
        let (name, trust) = (form.name("name")?, form.trust("trust", &ENROLLABLE)?);
        Ok(PeopleChange::Register { name, trust, introduced_at_ms: None })
    })
    .await
}

/// The change a session's form (`fields` and its CSRF token) asks for, asked of the desk.
async fn change_people(
    app: &App,
    session: &LoggedIn,
    headers: &HeaderMap,
    body: &[u8],
    fields: &[&str],
    change: impl FnOnce(&Form) -> Result<PeopleChange, FormError>,
) -> Response {
    match checked_form(session, headers, body, fields).and_then(|form| change(&form).map_err(bad_form)) {
        Ok(change) => ask(app, session, change).await,
        Err(response) => response,
    }
}

/// Asks the people desk, as the agent does for a spoken request, and shows the answer.
async fn ask(app: &App, session: &LoggedIn, change: PeopleChange) -> Response {
    let bus = app.console.bus.clone();
    let announce = |request_id| {
        let request = PeopleRequest { request_id, change: change.clone() };
        bus.publish(Source::Console, Event::PeopleRequested(request));
    };
    let outcome = app.console.parts.people.ask(change.clone(), app.console.parts.people_timeout, announce).await;
    let (status, notice) = match outcome {
        PeopleOutcome::Done { name, trust: Some(trust) } => (StatusCode::OK, format!("{name} is {trust} now.")),
        PeopleOutcome::Done { name, trust: None } => (StatusCode::OK, format!("{name} is forgotten.")),
        PeopleOutcome::Refused { reason } => (StatusCode::CONFLICT, format!("Not done: {reason}.")),
    };
    people(app, session, status, Some(notice))
}

async fn talk_page(State(app): State<App>, axum::Extension(session): axum::Extension<LoggedIn>) -> Markup {
    let people = (app.console.parts.list_people)().unwrap_or_default();
    pages::talk(&session.csrf, &people, "guest", None, None)
}

/// A typed line to the agent, as the person chosen (their trust) or as a guest.
async fn talk(
    State(app): State<App>,
    axum::Extension(session): axum::Extension<LoggedIn>,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    let form = match checked_form(&session, &headers, &body, &["text", "as"]) {
        Ok(form) => form,
        Err(response) => return response,
    };
    let people = match (app.console.parts.list_people)() {
        Ok(people) => people,
        Err(problem) => {
            let problem = format!("The people database cannot be read: {problem}");
            return (StatusCode::SERVICE_UNAVAILABLE, pages::talk(&session.csrf, &[], "guest", None, Some(&problem)))
                .into_response();
        }
    };
    let typed = form.text("text").map_err(bad_form).and_then(|text| {
        talk::checked_text(text)
            .map_err(|problem| bad_form(FormError { field: "text".into(), problem: format!("{text:?} {problem}") }))
    });
    let speaker = form.text("as").map_err(bad_form).and_then(|chosen| speaker(chosen, &people).map_err(bad_form));
    let (text, (chosen, person, trust)) = match (typed, speaker) {
        (Ok(text), Ok(speaker)) => (text, speaker),
        (Err(response), _) | (_, Err(response)) => return response,
    };
    let bus = &app.console.bus;
    let turn = bus.next_turn();
    // Subscribed before the words leave, so no reply can be missed.
    let events = bus.subscribe("console-talk");
    tracing::info!(%turn, as_person = ?person, %trust, "console: typed to the robot");
    bus.publish_in(Source::Console, Some(turn), Event::TextTyped { text: text.to_owned(), person, trust });
    let told = talk::told(events, turn, text, app.console.parts.talk_timeout).await;
    pages::talk(&session.csrf, &people, &chosen, Some(&told), None).into_response()
}

/// Who types: "guest", or a known person by name (their trust); the choice as the form had it.
fn speaker(chosen: &str, people: &[Person]) -> Result<(String, Option<String>, Trust), FormError> {
    if chosen == "guest" {
        return Ok((chosen.to_owned(), None, Trust::Guest));
    }
    match people.iter().find(|person| person.name.eq_ignore_ascii_case(chosen)) {
        Some(person) => Ok((person.name.clone(), Some(person.name.clone()), person.trust)),
        None => {
            let known: Vec<&str> = people.iter().map(|person| person.name.as_str()).collect();
            Err(FormError {
                field: "as".into(),
                problem: format!("{chosen:?} is nobody known: expected guest or one of [{}]", known.join(", ")),
            })
        }
    }
}

async fn turns_page(State(app): State<App>, axum::Extension(session): axum::Extension<LoggedIn>) -> Markup {
    let (latest, spreads) = {
        let turns = lock(&app.console.turns);
        (turns.latest(TURNS_SHOWN), turns.spreads())
    };
    pages::turns(&session.csrf, &latest, &spreads)
}

/// Turns the Turns page draws (its figures are over all it keeps).
const TURNS_SHOWN: usize = 20;

async fn camera_page(State(app): State<App>, axum::Extension(session): axum::Extension<LoggedIn>) -> Markup {
    let parts = &app.console.parts;
    pages::camera(
        &session.csrf,
        parts.camera.is_some() && !parts.snapshot_every_s.duration().is_zero(),
        parts.snapshot_every_s,
    )
}

/// The newest snapshot's faces (asking keeps the camera's snapshots coming for a while).
async fn camera_json(State(app): State<App>) -> Response {
    let mut camera = lock(&app.console.camera);
    camera.wanted_until = Some(Instant::now() + CAMERA_INTEREST);
    let body = match &camera.latest {
        Some(snapshot) => serde_json::json!({
            "snapshot": snapshot.mono_us,
            "width": snapshot.width,
            "height": snapshot.height,
            "faces": snapshot.faces.iter().map(|face| serde_json::json!({
                "bbox": face.bbox,
                "name": face.name,
                "trust": face.trust,
            })).collect::<Vec<_>>(),
        }),
        None => serde_json::json!({ "snapshot": null }),
    };
    ([(header::CACHE_CONTROL, "no-store")], axum::Json(body)).into_response()
}

async fn camera_jpg(State(app): State<App>) -> Response {
    match lock(&app.console.camera).latest.as_ref() {
        Some(snapshot) => {
            ([(header::CONTENT_TYPE, "image/jpeg"), (header::CACHE_CONTROL, "no-store")], snapshot.jpeg.clone())
                .into_response()
        }
        None => (StatusCode::NOT_FOUND, "no snapshot yet").into_response(),
    }
}

#[derive(serde::Deserialize)]
struct KindFilter {
    kind: Option<String>,
}

/// The `kind` filter, if it names an event kind.
fn event_kind(filter: KindFilter) -> Result<Option<String>, Response> {
    let Some(kind) = filter.kind.filter(|kind| !kind.is_empty()) else {
        return Ok(None);
    };
    if Event::TYPE_NAMES.contains(&kind.as_str()) {
        Ok(Some(kind))
    } else {
        Err(bad_form(FormError {
            field: "kind".into(),
            problem: format!("{kind:?} is not an event kind: expected one such as stop or screen_shown"),
        }))
    }
}

async fn events_page(
    State(app): State<App>,
    axum::Extension(session): axum::Extension<LoggedIn>,
    Query(filter): Query<KindFilter>,
) -> Response {
    match event_kind(filter) {
        Ok(kind) => {
            let recent: Vec<Arc<Line>> = lock(&app.console.recent_events)
                .iter()
                .filter(|line| kind.as_ref().is_none_or(|kind| &line.kind == kind))
                .cloned()
                .collect();
            pages::events(&session.csrf, kind.as_deref(), &recent).into_response()
        }
        Err(response) => response,
    }
}

async fn events_stream(State(app): State<App>, Query(filter): Query<KindFilter>) -> Response {
    match event_kind(filter) {
        Ok(kind) => lines(app.console.events.subscribe(), kind, app.shutdown.clone()).into_response(),
        Err(response) => response,
    }
}

async fn logs_page(State(app): State<App>, axum::Extension(session): axum::Extension<LoggedIn>) -> Markup {
    let recent: Vec<Arc<Line>> = lock(&app.console.recent_logs).iter().cloned().collect();
    pages::logs(&session.csrf, &recent)
}

async fn logs_stream(State(app): State<App>) -> Response {
    lines(app.console.logs.subscribe(), None, app.shutdown.clone()).into_response()
}

/// New lines as they come (`kind` only, if given); a browser that falls behind is told how
/// many it missed and goes on from the newest.
fn lines(
    receiver: broadcast::Receiver<Arc<Line>>,
    kind: Option<String>,
    shutdown: CancellationToken,
) -> Sse<impl Stream<Item = Result<SseEvent, std::convert::Infallible>>> {
    let updates = stream::unfold((receiver, kind), |(mut receiver, kind)| async move {
        loop {
            let event = match receiver.recv().await {
                Ok(line) if kind.as_ref().is_none_or(|kind| &line.kind == kind) => {
                    SseEvent::default().event("line").data(line.json.clone())
                }
                Ok(_) => continue,
                Err(broadcast::error::RecvError::Lagged(missed)) => {
                    SseEvent::default().event("missed").data(missed.to_string())
                }
                Err(broadcast::error::RecvError::Closed) => return None,
            };
            return Some((Ok(event), (receiver, kind)));
        }
    });
    sse(updates, shutdown)
}

async fn script() -> Response {
    ([(header::CONTENT_TYPE, "text/javascript; charset=utf-8")], include_str!("../assets/console.js")).into_response()
}
