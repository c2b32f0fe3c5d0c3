//! The broadcast bus, its state `watch`, and lag-aware subscribers.

use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError, mpsc};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use tokio::sync::{broadcast, watch};
use tokio::time::Instant;

use crate::envelope::{Envelope, SCHEMA_VERSION, TurnId};
use crate::event::{Event, Source};
use crate::state::RuntimeState;

/// Envelopes a subscriber may fall behind by before it lags (default of `bus.capacity`).
pub const DEFAULT_CAPACITY: usize = 1024;

/// The robot's one event bus. Cheap to clone; every clone publishes into the same order.
#[derive(Clone)]
pub struct Bus {
    shared: Arc<Shared>,
}

struct Shared {
    started: Instant,
    events: broadcast::Sender<Arc<Envelope>>,
    state: watch::Sender<RuntimeState>,
    /// Held across sequence assignment, reduction and broadcast so all three happen in one order.
    publishing: Mutex<Publishing>,
    next_turn: AtomicU64,
}

struct Publishing {
    seq: u64,
    /// Receivers that must see every envelope (recorder, simulator): unbounded, so they never lag.
    taps: Vec<mpsc::Sender<Arc<Envelope>>>,
}

impl fmt::Debug for Bus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Bus").field("since_start", &self.since_start()).finish_non_exhaustive()
    }
}

impl Bus {
    /// A bus whose clock starts now and whose state starts as `initial`.
    pub fn new(capacity: usize, initial: RuntimeState) -> Bus {
        let (events, _) = broadcast::channel(capacity.max(1));
        let (state, _) = watch::channel(initial);
        Bus {
            shared: Arc::new(Shared {
                started: Instant::now(),
                events,
                state,
                publishing: Mutex::new(Publishing { seq: 0, taps: Vec::new() }),
                next_turn: AtomicU64::new(1),
            }),
        }
    }

    /// Monotonic time since the bus started: the `now` of every pure rule.
    pub fn since_start(&self) -> Duration {
        self.shared.started.elapsed()
    }

    /// The instant the bus started, for converting rule times back to tokio instants.
    pub fn started(&self) -> Instant {
        self.shared.started
    }

    /// Publishes an event outside any conversation turn.
    pub fn publish(&self, source: Source, event: Event) -> Arc<Envelope> {
        self.publish_in(source, None, event)
    }

    /// Publishes an event: applies it to the state, updates the `watch`, then broadcasts it,
    /// so any receiver that sees envelope n also sees the state after n.
    pub fn publish_in(&self, source: Source, turn: Option<TurnId>, event: Event) -> Arc<Envelope> {
        let mut publishing = self.shared.publishing.lock().unwrap_or_else(PoisonError::into_inner);
        publishing.seq += 1;
        let envelope = Arc::new(Envelope {
            schema: SCHEMA_VERSION,
            seq: publishing.seq,
            mono_us: u64::try_from(self.since_start().as_micros()).unwrap_or(u64::MAX),
            wall_ms: wall_clock_ms(),
            source,
            turn,
            event,
        });
        self.shared.state.send_modify(|state| state.apply(&envelope));
        publishing.taps.retain(|tap| tap.send(Arc::clone(&envelope)).is_ok());
        // No receiver is not an error: events are facts, published whether or not anyone listens.
        let _ = self.shared.events.send(Arc::clone(&envelope));
        envelope
    }

    /// A new conversation turn id.
    pub fn next_turn(&self) -> TurnId {
        TurnId(self.shared.next_turn.fetch_add(1, Ordering::Relaxed))
    }

    /// Receives every envelope published from now on.
    pub fn subscribe(&self, name: &'static str) -> Subscriber {
        Subscriber { name, events: self.shared.events.subscribe(), state: self.shared.state.subscribe(), missed: 0 }
    }

    /// The latest state, updated before each broadcast.
    pub fn watch_state(&self) -> watch::Receiver<RuntimeState> {
        self.shared.state.subscribe()
    }

    /// A copy of the current state.
    pub fn snapshot(&self) -> RuntimeState {
        self.shared.state.borrow().clone()
    }

    /// A receiver of every envelope published from now on, in order, that never lags.
    /// Meant for whole-run consumers (recorder, simulator report) on their own thread or after the run.
    pub fn tap(&self) -> mpsc::Receiver<Arc<Envelope>> {
        let (sender, receiver) = mpsc::channel();
        self.shared.publishing.lock().unwrap_or_else(PoisonError::into_inner).taps.push(sender);
        receiver
    }

    /// Ends every tap: their receivers drain what was published and then report disconnection.
    pub fn close_taps(&self) {
        self.shared.publishing.lock().unwrap_or_else(PoisonError::into_inner).taps.clear();
    }
}

fn wall_clock_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |since| u64::try_from(since.as_millis()).unwrap_or(u64::MAX))
}

/// What a subscriber receives next.
#[derive(Debug)]
pub enum Delivery {
    /// The next envelope, in publication order.
    Event(Arc<Envelope>),
    /// The subscriber fell behind and `missed` envelopes are gone; `state` is the current truth to resync from.
    Resync {
        /// Envelopes dropped for this subscriber by this lag alone (the running total is [`Subscriber::missed`]).
        missed: u64,
        /// The state as it is now, read after the lag was seen.
        state: Box<RuntimeState>,
    },
}

/// A bus receiver that turns lag into an explicit resync instead of an error.
#[derive(Debug)]
pub struct Subscriber {
    name: &'static str,
    events: broadcast::Receiver<Arc<Envelope>>,
    state: watch::Receiver<RuntimeState>,
    missed: u64,
}

impl Subscriber {
    /// The next delivery, or `None` once the bus is gone.
    pub async fn recv(&mut self) -> Option<Delivery> {
        match self.events.recv().await {
            Ok(envelope) => Some(Delivery::Event(envelope)),
            Err(broadcast::error::RecvError::Lagged(missed)) => {
                self.missed += missed;
                tracing::warn!(
                    subscriber = self.name,
                    missed,
                    total = self.missed,
                    "lagged behind the bus; resyncing from state"
                );
                let state = Box::new(self.state.borrow_and_update().clone());
                Some(Delivery::Resync { missed, state })
            }
            Err(broadcast::error::RecvError::Closed) => None,
        }
    }

    /// Envelopes this subscriber has missed by lagging, in total.
    pub fn missed(&self) -> u64 {
        self.missed
    }

    /// The current state (as fresh as the last publication).
    pub fn state(&self) -> RuntimeState {
        self.state.borrow().clone()
    }
}
