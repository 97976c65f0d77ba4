//! Graceful shutdown as a value every part of the replay service listens to.
//!
//! Why this exists: STYLE.md (mini-redis) makes shutdown a first-class signal instead of
//! `process::exit`. The gRPC handlers (async) wait on it; the shm front end's threads and the
//! rate-limiter waits (sync) poll it between short waits, so a SIGTERM never has to wait for
//! a learner or an actor. Triggering is idempotent and cannot be undone.

use std::sync::Arc;

use tokio::sync::watch;

/// A shared, one-way "stop now" flag with an async wait.
#[derive(Clone, Debug)]
pub struct Shutdown {
    sender: Arc<watch::Sender<bool>>,
}

impl Default for Shutdown {
    fn default() -> Self {
        Self::new()
    }
}

impl Shutdown {
    pub fn new() -> Shutdown {
        Shutdown {
            sender: Arc::new(watch::channel(false).0),
        }
    }

    /// Asks everything listening to stop accepting work, finish what is in flight and return.
    pub fn trigger(&self) {
        self.sender.send_replace(true);
    }

    pub fn is_triggered(&self) -> bool {
        *self.sender.borrow()
    }

    /// Resolves once [`Shutdown::trigger`] was called (at once if it already was).
    pub async fn wait(&self) {
        let mut receiver = self.sender.subscribe();
        // The sender lives as long as `self`, so `wait_for` can only end by seeing `true`.
        let _ = receiver.wait_for(|triggered| *triggered).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn every_clone_sees_the_trigger_and_waits_end() {
        let shutdown = Shutdown::new();
        let listener = shutdown.clone();
        assert!(!listener.is_triggered());
        let waiting = tokio::spawn(async move { listener.wait().await });
        shutdown.trigger();
        waiting.await.unwrap();
        assert!(shutdown.is_triggered());
        shutdown.wait().await; // already triggered: returns at once
    }
}
