//! The agent child: transcripts in, replies, beeps and authorised motion out.

use botronka_bus::policy::{AuthorizedMotion, Requester};
use botronka_bus::{ActorContext, BeepPattern, Delivery, Event, Reply, Source, Speech, SpeechKind};
use tokio::sync::mpsc::Sender;

use crate::agent::{AgentRules, decide};
use crate::fast::ClockTime;
use crate::gate::Action;

/// The local time of day.
pub fn clock_now() -> ClockTime {
    use chrono::Timelike;
    let now = chrono::Local::now();
    ClockTime { hour: now.hour(), minute: now.minute() }
}

/// Runs the agent until shutdown: every transcript gets a reply, in the turn it belongs to.
pub async fn run_agent(
    ctx: ActorContext,
    rules: AgentRules,
    plans: Sender<AuthorizedMotion>,
) -> Result<(), std::convert::Infallible> {
    let mut events = ctx.bus.subscribe("agent");
    loop {
        let delivery = tokio::select! {
            () = ctx.shutdown.cancelled() => return Ok(()),
            delivery = events.recv() => delivery,
        };
        let envelope = match delivery {
            Some(Delivery::Event(envelope)) => envelope,
            Some(Delivery::Resync { missed, .. }) => {
                tracing::warn!(missed, "the agent missed transcripts");
                continue;
            }
            None => return Ok(()),
        };
        let Event::UtteranceTranscribed { text, .. } = &envelope.event else { continue };
        let turn = envelope.turn;
        let state = ctx.bus.snapshot();
        let requester = Requester { person: state.person.clone(), trust: state.trust };
        let outcome = decide(text, &requester, rules, clock_now(), turn);
        tracing::info!(utterance = %outcome.utterance, route = ?outcome.route, allowed = outcome.verdict.allowed(), "reply decided");
        let speech = outcome.verdict.speech(&outcome.decision);
        ctx.bus.publish_in(
            Source::Agent,
            turn,
            Event::ReplyDecided(Reply {
                user_text: outcome.utterance.clone(),
                route: outcome.route,
                decision: outcome.decision.clone(),
                allowed: outcome.verdict.allowed(),
                refusal: outcome.verdict.refusal.clone(),
            }),
        );
        ctx.bus.publish_in(Source::Agent, turn, Event::Say(Speech { text: speech, kind: SpeechKind::Reply }));
        match outcome.verdict.action {
            Some(Action::Beep) => {
                let pattern = BeepPattern::Countdown { steps: 1, interval_s: 0.05 };
                ctx.bus.publish_in(Source::Agent, turn, Event::Beep { pattern });
            }
            Some(Action::Move(motion)) => {
                if plans.send(motion).await.is_err() {
                    tracing::error!("the motion child is gone; the plan is dropped");
                }
            }
            Some(Action::Speak) | None => {}
        }
    }
}
