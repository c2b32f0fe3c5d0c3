//! Test helpers shared by Botronka's crates: bus probes now; scripted worlds and fault injectors
//! join as the capability issues need them; [`fuzz`] damages valid samples for fuzzing.

pub mod fuzz;

use std::sync::Arc;
use std::time::Duration;

use botronka_bus::{Bus, Delivery, Envelope, Event, Face, Identity, RuntimeState, StateLimits, Subscriber, Trust};

/// A bus with the default limits and room for bursts.
pub fn test_bus() -> Bus {
    Bus::new(1024, RuntimeState::new(StateLimits::default()))
}

/// One face in view, recognised as `name` with `trust` (stable when named), as vision reports it.
pub fn one_face(name: Option<&str>, trust: Trust) -> Identity {
    let name = name.map(str::to_owned);
    let face = Face { bbox: [100, 80, 120, 120], name: name.clone(), trust, distance: None };
    Identity {
        face_present: true,
        faces: vec![face],
        stable: name.is_some(),
        name,
        trust,
        owner_in_view: trust == Trust::Owner,
        ..Identity::nobody()
    }
}

/// Watches a bus from the moment it is created.
#[derive(Debug)]
pub struct Probe {
    subscriber: Subscriber,
}

impl Probe {
    /// Subscribes to `bus` (as `probe`): sees only what is published after this call.
    pub fn new(bus: &Bus) -> Probe {
        Probe { subscriber: bus.subscribe("probe") }
    }

    /// The next envelope whose event satisfies `wanted`; panics if the bus closes or `within` passes.
    pub async fn expect(&mut self, within: Duration, wanted: impl Fn(&Event) -> bool) -> Arc<Envelope> {
        let search = async {
            loop {
                match self.subscriber.recv().await {
                    Some(Delivery::Event(envelope)) if wanted(&envelope.event) => return envelope,
                    Some(_) => {}
                    None => panic!("the bus closed before the expected event"),
                }
            }
        };
        tokio::time::timeout(within, search).await.unwrap_or_else(|_| panic!("no expected event within {within:?}"))
    }

    /// Every event published until `within` has passed.
    pub async fn collect_for(&mut self, within: Duration) -> Vec<Arc<Envelope>> {
        let mut seen = Vec::new();
        let deadline = tokio::time::Instant::now() + within;
        while let Ok(Some(delivery)) = tokio::time::timeout_at(deadline, self.subscriber.recv()).await {
            if let Delivery::Event(envelope) = delivery {
                seen.push(envelope);
            }
        }
        seen
    }
}
