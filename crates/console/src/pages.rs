//! The console's pages, rendered on the robot (maud); `assets/console.js` keeps them live.

use std::sync::Arc;

use botronka_bus::{RuntimeState, Trust};
use maud::{DOCTYPE, Markup, PreEscaped, html};

use crate::live::LiveView;
use crate::talk::Told;
use crate::turns::{Spread, Stage, Turn};
use crate::{Line, Person};

const STYLE: &str = include_str!("../assets/console.css");

/// The pages a person browses to, with their names in the menu.
pub(crate) const PAGES: [(&str, &str); 7] = [
    ("/", "Live"),
    ("/camera", "Camera"),
    ("/people", "People"),
    ("/talk", "Talk"),
    ("/turns", "Turns"),
    ("/events", "Events"),
    ("/logs", "Logs"),
];

/// `path` if it is one of the [`PAGES`]: the only places a login sends a browser back to.
pub(crate) fn page_path(path: &str) -> Option<&'static str> {
    PAGES.iter().map(|&(page, _)| page).find(|&page| page == path)
}

fn page(title: &str, csrf: Option<&str>, body: Markup) -> Markup {
    html! {
        (DOCTYPE)
        html lang="en" {
            head {
                meta charset="utf-8";
                meta name="viewport" content="width=device-width, initial-scale=1";
                title { "Botronka · " (title) }
                style { (PreEscaped(STYLE)) }
            }
            body {
                @if let Some(csrf) = csrf {
                    nav {
                        strong { "Botronka" }
                        @for (path, name) in PAGES {
                            a href=(path) { (name) }
                        }
                        form method="post" action="/logout" class="logout" {
                            input type="hidden" name="csrf" value=(csrf);
                            button type="submit" { "Log out" }
                        }
                    }
                }
                main data-csrf=[csrf] { (body) }
                @if csrf.is_some() {
                    script src="/console.js" {}
                }
            }
        }
    }
}

/// The login page; `back_to` is the page to open once logged in.
pub(crate) fn login(problem: Option<&str>, back_to: &str) -> Markup {
    page(
        "Log in",
        None,
        html! {
            h1 { "Botronka console" }
            p { "Enter the console's token (on the robot: " code { "botronka console-token" } ")." }
            @if let Some(problem) = problem {
                p.problem role="alert" { (problem) }
            }
            form method="post" action="/login" {
                input type="hidden" name="next" value=(back_to);
                input type="password" name="token" id="token" autocomplete="current-password" required autofocus;
                button type="submit" id="login" { "Log in" }
            }
        },
    )
}

fn stop_button(csrf: &str) -> Markup {
    html! {
        form method="post" action="/stop" id="stop-form" {
            input type="hidden" name="csrf" value=(csrf);
            button type="submit" id="stop" class="stop" { "STOP" }
        }
        p id="stop-status" aria-live="polite" {}
    }
}

pub(crate) fn live(csrf: &str, view: &LiveView) -> Markup {
    let yes_no = |on: bool| if on { "yes" } else { "no" };
    page(
        "Live",
        Some(csrf),
        html! {
            div.live data-page="live" {
                section.face {
                    img id="oled" src={ "/display.png?screen=" (view.screen) } alt="the OLED face" width="384" height="192";
                    p { span data-field="emotion" { (view.emotion) } " · " span data-field="subtitle" { (view.subtitle) } }
                    p { "Mic " span data-field="mic_on" { (if view.mic_on { "open" } else { "closed" }) } }
                }
                section { (stop_button(csrf)) }
                section {
                    h2 { "Now" }
                    dl {
                        dt { "In view" } dd data-field="in_view" { (in_view(view)) }
                        dt { "Conversation" } dd data-field="mode" { (view.mode) }
                        dt { "Listening" } dd data-field="listening" { (yes_no(view.listening)) }
                        dt { "Speaking" } dd data-field="speaking" { (yes_no(view.speaking)) }
                        dt { "Thinking" } dd data-field="thinking" { (yes_no(view.thinking)) }
                        dt { "Wheels" } dd data-field="moving" { (if view.moving { "moving" } else { "still" }) }
                        dt { "Front distance" } dd data-field="range" { (view.range) }
                        dt { "Health" } dd data-field="health" { (joined(&view.health, "fine")) }
                        dt { "Degraded" } dd data-field="degraded" { (joined(&view.degraded, "none")) }
                    }
                }
                section {
                    h2 { "Children" }
                    table id="children" {
                        thead { tr { th { "child" } th { "running" } th { "restarts" } th { "last failure" } } }
                        tbody {
                            @for child in &view.children {
                                tr {
                                    td { (child.name) }
                                    td { (yes_no(child.row.running)) }
                                    td { (child.row.restarts) }
                                    td { (child.row.failure.as_deref().unwrap_or("")) }
                                }
                            }
                        }
                    }
                }
            }
        },
    )
}

/// Who is in view, as the Live page words it (the script words it the same way).
pub(crate) fn in_view(view: &LiveView) -> String {
    match (&view.in_view.person, view.in_view.face) {
        (Some(person), _) => format!("{person} ({})", view.in_view.trust),
        (None, true) => format!("someone ({})", view.in_view.trust),
        (None, false) => "nobody".to_owned(),
    }
}

fn joined(items: &[String], none: &str) -> String {
    if items.is_empty() { none.to_owned() } else { items.join("; ") }
}

fn trust_options(options: &[Trust], selected: Trust) -> Markup {
    html! {
        @for trust in options {
            option value=(trust) selected[*trust == selected] { (trust) }
        }
    }
}

pub(crate) fn people(
    csrf: &str,
    listed: Result<Vec<Person>, String>,
    state: &RuntimeState,
    notice: Option<&str>,
) -> Markup {
    let one_stranger = state.face_present && state.person.is_none() && state.faces_in_view <= 1;
    page(
        "People",
        Some(csrf),
        html! {
            h1 { "People" }
            @if let Some(notice) = notice {
                p.notice id="notice" role="status" { (notice) }
            }
            @match listed {
                Err(problem) => p.problem { "The people database cannot be read: " (problem) },
                Ok(people) if people.is_empty() => p { "Nobody is known yet." },
                Ok(people) => table id="people" {
                    thead { tr { th { "name" } th { "trust" } th { "photos" } th { "change trust" } th {} } }
                    tbody {
                        @for person in &people {
                            tr data-person=(person.name) {
                                td { (person.name) }
                                td.trust { (person.trust) }
                                td { (person.photos) }
                                td {
                                    form method="post" action="/people/trust" {
                                        input type="hidden" name="csrf" value=(csrf);
                                        input type="hidden" name="name" value=(person.name);
                                        select name="trust" { (trust_options(&[Trust::Guest, Trust::Friend, Trust::Owner], person.trust)) }
                                        button type="submit" { "Set" }
                                    }
                                }
                                td {
                                    form method="post" action="/people/forget" data-confirm={ "Forget " (person.name) "?" } {
                                        input type="hidden" name="csrf" value=(csrf);
                                        input type="hidden" name="name" value=(person.name);
                                        button type="submit" { "Forget" }
                                    }
                                }
                            }
                        }
                    }
                },
            }
            p.hint { "The last OWNER stays: promote someone else first." }
            h2 { "Enrol the face in view" }
            @if one_stranger {
                form method="post" action="/people/enrol" data-confirm="Enrol the face in view under this name?" {
                    input type="hidden" name="csrf" value=(csrf);
                    label { "Name " input type="text" name="name" required maxlength="62"; }
                    select name="trust" { (trust_options(&[Trust::Guest, Trust::Friend], Trust::Guest)) }
                    button type="submit" { "Enrol" }
                }
            } @else {
                p { "Enrolling needs exactly one unknown face in view." }
            }
        },
    )
}

pub(crate) fn camera(csrf: &str, on: bool, every: botronka_bus::config::Seconds) -> Markup {
    page(
        "Camera",
        Some(csrf),
        html! {
            h1 { "Camera" }
            @if on {
                p.indicator id="camera-on" { "● Camera snapshots are on: one every " (every) " s while this page is open." }
                div.camera data-page="camera" {
                    img id="snapshot" alt="the newest camera snapshot";
                    svg id="boxes" {}
                }
            } @else {
                p id="camera-off" { "Camera snapshots are off (" code { "[perception.vision] snapshot_every_s" } " = 0)." }
            }
        },
    )
}

pub(crate) fn events(csrf: &str, kind: Option<&str>, recent: &[Arc<Line>]) -> Markup {
    page(
        "Events",
        Some(csrf),
        html! {
            h1 { "Events" }
            form method="get" action="/events" {
                label { "Kind " select name="kind" {
                    option value="" selected[kind.is_none()] { "every kind" }
                    @for name in botronka_bus::Event::TYPE_NAMES {
                        option value=(name) selected[kind == Some(*name)] { (name) }
                    }
                } }
                button type="submit" { "Show" }
            }
            (lines("events", &{ let mut stream = "/events/stream".to_owned(); if let Some(kind) = kind { stream.push_str("?kind="); stream.push_str(kind); } stream }, ["t (s)", "kind", "from", "event"], recent))
        },
    )
}

pub(crate) fn logs(csrf: &str, recent: &[Arc<Line>]) -> Markup {
    page(
        "Logs",
        Some(csrf),
        html! {
            h1 { "Log" }
            (lines("logs", "/logs/stream", ["time (UTC)", "level", "target", "message"], recent))
        },
    )
}

/// A table of lines, newest first; the script adds new ones at the top.
fn lines(page: &str, stream: &str, heads: [&str; 4], recent: &[Arc<Line>]) -> Markup {
    html! {
        table id="lines" data-page=(page) data-stream=(stream) {
            thead { tr { @for head in heads { th { (head) } } } }
            tbody {
                @for line in recent.iter().rev() {
                    tr class=(line.kind) { td { (line.at) } td { (line.kind) } td { (line.origin) } td { code { (line.what) } } }
                }
            }
        }
    }
}

/// Talk: a line typed to the agent as someone known or as a guest, and what became of the last one.
pub(crate) fn talk(csrf: &str, people: &[Person], chosen: &str, told: Option<&Told>, problem: Option<&str>) -> Markup {
    page(
        "Talk",
        Some(csrf),
        html! {
            h1 { "Talk to the robot" }
            p.hint { "Typed words go to the agent as if the chosen person had said them alone in front of the robot: motion still needs the policy gate and the range finder." }
            @if let Some(problem) = problem {
                p.problem role="alert" { (problem) }
            }
            form method="post" action="/talk" id="talk-form" {
                input type="hidden" name="csrf" value=(csrf);
                label { "As " select name="as" id="as" {
                    option value="guest" selected[chosen == "guest"] { "a guest" }
                    @for person in people {
                        option value=(person.name) selected[chosen == person.name] { (person.name) " (" (person.trust) ")" }
                    }
                } }
                input type="text" name="text" id="text" required maxlength=(crate::talk::MAX_TEXT) autofocus placeholder="move forward for two seconds";
                button type="submit" id="say" { "Say" }
            }
            @if let Some(told) = told {
                section id="told" {
                    h2 { "“" (told.utterance) "”" }
                    dl {
                        dt { "route" } dd id="route" { (told.route()) }
                        dt { "policy" } dd id="policy" { (told.policy()) }
                        dt { "motion" } dd id="motion" { (told.motion()) }
                        dt { "actuation" } dd id="actuation" { (told.actuation.as_deref().unwrap_or("—")) }
                        dt { "said" } dd id="said" { (told.said.join(" ")) }
                    }
                    h3 { "As " code { "botronka chat --json" } " prints it" }
                    pre id="verdict" { code { (told.json()) } }
                }
            }
        },
    )
}

/// Milliseconds, with a decimal below ten.
fn ms(time: Option<std::time::Duration>) -> String {
    match time {
        None => "—".to_owned(),
        Some(time) if time.as_millis() < 10 => format!("{:.1} ms", time.as_secs_f64() * 1000.0),
        Some(time) => format!("{} ms", time.as_millis()),
    }
}

/// Turns: the latest turns as latency waterfalls, and each stage's spread.
pub(crate) fn turns(csrf: &str, latest: &[Turn], spreads: &[Spread]) -> Markup {
    // The bars share one scale: the slowest stage shown.
    let longest = latest.iter().flat_map(|turn| turn.stages.iter().flatten()).max().copied().unwrap_or_default();
    let width = |time: std::time::Duration| {
        if longest.is_zero() { 0.0 } else { 100.0 * time.as_secs_f64() / longest.as_secs_f64() }
    };
    page(
        "Turns",
        Some(csrf),
        html! {
            h1 { "Turns" }
            p.hint { "Each stage in milliseconds after the end of speech, from the bus's own timestamps." }
            table id="spreads" {
                thead { tr { th { "stage" } th { "turns" } th { "p50" } th { "p95" } } }
                tbody {
                    @for spread in spreads {
                        tr data-stage=(spread.stage.label()) { td { (spread.stage.label()) } td { (spread.turns) } td.p50 { (ms(spread.p50)) } td.p95 { (ms(spread.p95)) } }
                    }
                }
            }
            @if latest.is_empty() {
                p id="no-turns" { "No turn yet: say something to the robot, or type on the Talk page." }
            }
            @for turn in latest {
                section.turn data-turn=(turn.turn.0) {
                    h2 { "“" (turn.utterance) "”" small { " " (turn.turn) @if turn.typed { ", typed" } } }
                    table.waterfall {
                        @for stage in Stage::ALL {
                            tr {
                                th { (stage.label()) }
                                td.time { (ms(turn.stage(stage))) }
                                td.bar { @if let Some(time) = turn.stage(stage) {
                                    span style={ "width:" (format!("{:.1}", width(time))) "%" } {}
                                } }
                            }
                        }
                    }
                }
            }
        },
    )
}
