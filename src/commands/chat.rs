//! `botronka chat`: the real agent and policy on typed text.

use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use tokio_util::sync::CancellationToken;

use super::runtime;
use crate::output::print_stdout;
use crate::settings::Settings;

/// The real agent and policy on typed text: how people try the robot without a microphone, and how
/// the agent is tested end to end.
pub(crate) fn chat(
    settings: &Settings,
    trust: botronka_bus::Trust,
    as_person: Option<String>,
    no_llm: bool,
    json: bool,
) -> anyhow::Result<ExitCode> {
    use std::io::BufRead as _;

    use botronka_cognition::llm::{LlamaServer, Llm};
    use botronka_cognition::{AgentCore, AgentSettings, Heard, Now, clock_now};

    let (person, trust) = match as_person {
        Some(name) => {
            let db = botronka_perception::people::PeopleDb::load(&settings.paths.people_db)?;
            let known = db.find(&name).ok_or_else(|| {
                let names: Vec<&str> = db.people().iter().map(|p| p.name.as_str()).collect();
                anyhow::anyhow!(
                    "--as {name:?}: not in the people database {} (known: {})",
                    settings.paths.people_db.display(),
                    if names.is_empty() { "nobody".to_owned() } else { names.join(", ") }
                )
            })?;
            (Some(known.name.to_string()), known.trust)
        }
        None => (None, trust),
    };
    let runtime = runtime()?;
    // People administration goes to a vision child without a camera on the configured database.
    let (desk, jobs) = botronka_bus::people::PeopleDesk::channel();
    let eyes = botronka_perception::vision::VisionDevices {
        faces: None,
        people_db: settings.paths.people_db.clone(),
        recovers: false,
        jobs,
        snapshots: None,
    };
    let state = crate::app::initial_state(settings);
    let vision_ctx =
        botronka_bus::ActorContext::new(botronka_bus::Bus::new(64, state.clone()), CancellationToken::new());
    let vision_config = settings.perception.vision.clone();
    runtime.spawn(async move { botronka_perception::vision::run(vision_ctx, &vision_config, eyes).await });
    let llm = if no_llm || !settings.cognition.llm.enabled {
        None
    } else {
        let client = LlamaServer::new(settings.cognition.llm.client_settings())?;
        let ready = runtime.block_on(async { tokio::time::timeout(Duration::from_secs(2), client.ready()).await });
        if ready == Ok(true) {
            Some(Arc::new(client) as Arc<dyn Llm>)
        } else {
            tracing::warn!(url = %settings.cognition.llm.url, "llama-server is not ready; answering with the fast path only");
            None
        }
    };
    let agent = AgentSettings { llm, ..crate::app::agent_settings(settings) };
    let mut core = AgentCore::new(agent.core());
    // Whoever types is alone with the robot, with the trust they chose.
    let requester = botronka_bus::policy::Requester::alone(person, trust);
    let started = runtime.block_on(async { tokio::time::Instant::now() });
    for line in std::io::stdin().lock().lines() {
        let line = line.context("cannot read stdin")?;
        if line.trim().is_empty() {
            continue;
        }
        let now = Now { since_start: started.elapsed(), clock: clock_now() };
        let heard = Heard { text: line, turn: None, speech_ended: now.since_start, typed_by: Some(requester.clone()) };
        let told = runtime.block_on(tell(&mut core, now, heard, &agent, &desk, &state));
        print_stdout(&format!("{}\n", if json { told.json().to_string() } else { told.text() }));
    }
    Ok(ExitCode::SUCCESS)
}

/// One typed turn, carried out as far as `botronka chat` can: nothing moves, people change.
#[derive(Debug, Default)]
struct Told {
    utterance: String,
    reply: Option<botronka_bus::Reply>,
    said: Vec<String>,
    /// The people database was asked to change: the decision is what was said about it.
    administered: bool,
}

impl Told {
    /// The decided reply; for a change of people, what was said about it.
    fn reply(&self) -> botronka_bus::Reply {
        match &self.reply {
            Some(reply) if !self.administered => reply.clone(),
            _ => {
                let outcome = botronka_cognition::administration(&self.utterance, &self.said.join(" "));
                botronka_bus::Reply {
                    user_text: outcome.utterance,
                    route: outcome.route,
                    decision: outcome.decision,
                    allowed: true,
                    refusal: None,
                }
            }
        }
    }

    /// The reply as the JSON line `chat --json` prints.
    fn json(&self) -> serde_json::Value {
        self.reply().verdict_json()
    }

    /// The reply as `chat` prints it for people.
    fn text(&self) -> String {
        let mut reply = format!("> {}\n{}", self.utterance.trim(), self.said.join(" "));
        if let Some(plan) = self.reply().allowed_motion() {
            let how = match (plan.follow_target_cm, plan.duration_s) {
                (Some(cm), _) => format!(" at {cm} cm"),
                (None, Some(s)) => format!(" for {s} s"),
                (None, None) => String::new(),
            };
            reply.push_str(&format!("  [{}{how}]", plan.action));
        }
        reply
    }
}

/// Runs `heard` through the agent's core to the end of its turn: the LLM consulted, people
/// changes asked of the vision child behind `desk`; motion is only reported.
async fn tell(
    core: &mut botronka_cognition::AgentCore,
    now: botronka_cognition::Now,
    heard: botronka_cognition::Heard,
    agent: &botronka_cognition::AgentSettings,
    desk: &botronka_bus::people::PeopleDesk,
    state: &botronka_bus::RuntimeState,
) -> Told {
    use botronka_bus::{Event, SpeechKind};
    use botronka_cognition::{Effect, Input};

    let mut told = Told { utterance: heard.text.clone(), ..Told::default() };
    let mut input = Some(Input::Heard(heard));
    while let Some(next) = input.take() {
        for effect in core.step(now, next, state) {
            match effect {
                Effect::Publish { event: Event::ReplyDecided(reply), .. } => told.reply = Some(reply),
                Effect::Publish { event: Event::Say(speech), .. } if speech.kind == SpeechKind::Reply => {
                    told.said.push(speech.text);
                }
                Effect::Publish { .. } => {}
                Effect::Consult { request, budget, .. } => {
                    // The reply is printed whole: its sentences as they stream are not needed here.
                    let (sentences, _) = tokio::sync::mpsc::unbounded_channel();
                    let consultation = match &agent.llm {
                        Some(llm) => {
                            botronka_cognition::consult(&**llm, &request, budget, &sentences, &agent.rules).await
                        }
                        None => botronka_cognition::Consultation::Failed("no LLM".into()),
                    };
                    input = Some(Input::Consulted { consultation, said: String::new() });
                }
                // Reported by the reply's verdict; nothing moves here.
                Effect::Move { announce, .. } => told.said.extend(announce),
                Effect::ChangePeople { change, .. } => {
                    let outcome = desk.ask(change.clone(), agent.people.answer_timeout, |_| {}).await;
                    told.said.push(botronka_cognition::admin::result_speech(&change, &outcome));
                    told.administered = true;
                }
            }
        }
    }
    told
}
