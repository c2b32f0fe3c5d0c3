//! The agent child on the real bus: a transcript in, a reply, speech and an authorised plan out.

use botronka_bus::motion::MotionAction;
use botronka_bus::{ActorContext, Event, Identity, Source, Trust};
use botronka_cognition::{AgentRules, run_agent};
use botronka_testkit::{Probe, test_bus};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

fn rules() -> AgentRules {
    AgentRules { policy: Default::default(), limits: Default::default() }
}

#[tokio::test(start_paused = true)]
async fn a_friend_in_view_asking_to_move_gets_a_plan_and_a_reply_in_the_same_turn() {
    let bus = test_bus();
    let mut probe = Probe::new(&bus);
    let (plans, mut received) = tokio::sync::mpsc::channel(4);
    let ctx = ActorContext { bus: bus.clone(), shutdown: CancellationToken::new() };
    tokio::spawn(run_agent(ctx, rules(), plans));
    tokio::task::yield_now().await;
    let anna = Identity {
        face_present: true,
        name: Some("anna".into()),
        trust: Trust::Friend,
        stable: true,
        ..Identity::nobody()
    };
    bus.publish(Source::Vision, Event::IdentityObserved(anna));
    let turn = bus.next_turn();
    bus.publish_in(
        Source::Stt,
        Some(turn),
        Event::UtteranceTranscribed { text: "Move forward for two seconds.".into(), stt_ms: 600 },
    );
    let reply = probe.expect(Duration::from_secs(1), |event| matches!(event, Event::ReplyDecided(_))).await;
    assert_eq!(reply.turn, Some(turn));
    let say = probe.expect(Duration::from_secs(1), |event| matches!(event, Event::Say(_))).await;
    assert!(matches!(&say.event, Event::Say(speech) if speech.text == "Moving forward."));
    let plan = received.recv().await.expect("a plan");
    assert_eq!(
        (plan.plan().action, plan.plan().duration_s, plan.person()),
        (MotionAction::Forward, Some(2.0), Some("anna"))
    );
}

#[tokio::test(start_paused = true)]
async fn a_stranger_is_refused_aloud_and_nothing_moves() {
    let bus = test_bus();
    let mut probe = Probe::new(&bus);
    let (plans, mut received) = tokio::sync::mpsc::channel(4);
    let ctx = ActorContext { bus: bus.clone(), shutdown: CancellationToken::new() };
    tokio::spawn(run_agent(ctx, rules(), plans));
    tokio::task::yield_now().await;
    bus.publish(Source::Vision, Event::IdentityObserved(Identity { face_present: true, ..Identity::nobody() }));
    bus.publish_in(
        Source::Stt,
        Some(bus.next_turn()),
        Event::UtteranceTranscribed { text: "move forward".into(), stt_ms: 600 },
    );
    let say = probe.expect(Duration::from_secs(1), |event| matches!(event, Event::Say(_))).await;
    assert!(matches!(&say.event, Event::Say(speech) if speech.text.starts_with("I cannot do that right now: ")));
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(received.try_recv().is_err(), "no plan for a stranger");
}
