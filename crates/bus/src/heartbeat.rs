//! Heartbeats: proof that a child's loop still turns, not merely that its task exists.
//!
//! A loop that blocks (a device call that never returns, a spin) keeps its task alive and its
//! child "running". The loop beats every turn; the supervisor aborts and restarts a child that
//! has been silent past its deadline, and systemd's watchdog is fed only while the critical ones beat.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use tokio::time::Instant;

/// One child's heartbeat, shared by the loop that beats and whoever watches it.
#[derive(Clone, Debug)]
pub struct Heartbeat {
    inner: Arc<Beats>,
}

#[derive(Debug)]
struct Beats {
    base: Instant,
    /// Microseconds from `base` to the last beat.
    last_us: AtomicU64,
}

impl Default for Heartbeat {
    fn default() -> Heartbeat {
        Heartbeat::new()
    }
}

impl Heartbeat {
    /// A heartbeat that has just beaten.
    pub fn new() -> Heartbeat {
        Heartbeat { inner: Arc::new(Beats { base: Instant::now(), last_us: AtomicU64::new(0) }) }
    }

    /// The loop turned.
    pub fn beat(&self) {
        let since_base = u64::try_from(self.inner.base.elapsed().as_micros()).unwrap_or(u64::MAX);
        self.inner.last_us.fetch_max(since_base, Ordering::Relaxed);
    }

    /// How long since the last beat.
    pub fn silent_for(&self) -> Duration {
        let last = self.inner.base + Duration::from_micros(self.inner.last_us.load(Ordering::Relaxed));
        Instant::now().saturating_duration_since(last)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(start_paused = true)]
    async fn silence_is_measured_from_the_last_beat() {
        let heart = Heartbeat::new();
        let watcher = heart.clone();
        tokio::time::advance(Duration::from_millis(300)).await;
        assert_eq!(watcher.silent_for(), Duration::from_millis(300));
        heart.beat();
        tokio::time::advance(Duration::from_millis(40)).await;
        assert_eq!(watcher.silent_for(), Duration::from_millis(40));
    }
}
