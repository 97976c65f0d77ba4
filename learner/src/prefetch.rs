//! The next batch, read on its own thread while the current one trains.
//!
//! A `BatchSource` fills a `Batch` by copying a sampled batch out of replay's shared memory
//! (or decoding a gRPC message): ~13 MB for 16 x 64, and whatever replay's rate limiter makes
//! it wait. [`Prefetcher`] moves that onto a thread that owns the source: two batches
//! circulate, one being trained on while the other is filled, so the learner's loop finds
//! the next batch ready when an update ends. [`Inline`] reads on the caller's thread (the
//! `prefetch = false` setting, and the baseline of the comparison in the README).

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::thread::JoinHandle;
use std::time::Duration;

use hrl_agent::Batch;
use hrl_replay::{BatchSource, SourceError};

/// How the learner's loop gets batches.
pub trait Batches {
    /// The next batch, waiting up to `timeout` (`SourceError::Timeout` when none came).
    fn next(&mut self, timeout: Duration) -> Result<Batch, SourceError>;
    /// Hands a batch back for reuse of its allocations once the update is done with it.
    fn recycle(&mut self, batch: Batch);
}

/// Reads each batch when asked, on the caller's thread.
pub struct Inline {
    source: Box<dyn BatchSource>,
    spare: Option<Batch>,
}

impl Inline {
    pub fn new(source: Box<dyn BatchSource>) -> Inline {
        Inline {
            source,
            spare: None,
        }
    }
}

impl Batches for Inline {
    fn next(&mut self, timeout: Duration) -> Result<Batch, SourceError> {
        let mut batch = self
            .spare
            .take()
            .unwrap_or_else(|| Batch::zeros(0, 0, 0, 0));
        match self.source.next_batch_into(&mut batch, timeout) {
            Ok(()) => Ok(batch),
            Err(e) => {
                self.spare = Some(batch);
                Err(e)
            }
        }
    }

    fn recycle(&mut self, batch: Batch) {
        self.spare = Some(batch);
    }
}

/// Reads batches ahead on a thread of its own; see the module doc.
pub struct Prefetcher {
    ready: Option<Receiver<Result<Batch, SourceError>>>,
    free: Option<SyncSender<Batch>>,
    thread: Option<JoinHandle<()>>,
}

/// How long the reading thread waits for one batch before it tries again (and notices a
/// learner that has stopped).
const READ_TIMEOUT: Duration = Duration::from_millis(500);

impl Prefetcher {
    /// Starts the reading thread; `buffers` batches circulate (at least 2: one trained on,
    /// one filled).
    pub fn start(mut source: Box<dyn BatchSource>, buffers: usize) -> Prefetcher {
        let buffers = buffers.max(2);
        // A filled batch waits in `ready` (one at most; the thread then blocks on it). Every
        // other buffer is in `free`, being filled, or held by the learner.
        let (ready_tx, ready) = mpsc::sync_channel::<Result<Batch, SourceError>>(1);
        let (free, free_rx) = mpsc::sync_channel::<Batch>(buffers);
        for _ in 0..buffers {
            free.send(Batch::zeros(0, 0, 0, 0))
                .expect("the free queue has room for every buffer");
        }
        let thread = std::thread::Builder::new()
            .name("batch-prefetch".into())
            .spawn(move || {
                // Ends when the learner drops its end of either queue, or on a source error
                // that is not a timeout (sent on first).
                while let Ok(mut batch) = free_rx.recv() {
                    loop {
                        match source.next_batch_into(&mut batch, READ_TIMEOUT) {
                            Ok(()) => break,
                            Err(SourceError::Timeout { .. }) => {}
                            Err(e) => {
                                let _ = ready_tx.send(Err(e));
                                return;
                            }
                        }
                        // Replay has nothing yet: keep the buffer and try again, unless the
                        // learner is gone.
                        if ready_tx
                            .try_send(Err(SourceError::Timeout {
                                waited: READ_TIMEOUT,
                                last_error: "still waiting for replay".into(),
                            }))
                            .is_err_and(|e| matches!(e, mpsc::TrySendError::Disconnected(_)))
                        {
                            return;
                        }
                    }
                    if ready_tx.send(Ok(batch)).is_err() {
                        return;
                    }
                }
            })
            .expect("spawning the batch prefetch thread");
        Prefetcher {
            ready: Some(ready),
            free: Some(free),
            thread: Some(thread),
        }
    }
}

impl Batches for Prefetcher {
    fn next(&mut self, timeout: Duration) -> Result<Batch, SourceError> {
        let ready = self.ready.as_ref().expect("receiver kept until drop");
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match ready.recv_timeout(left) {
                Ok(Ok(batch)) => return Ok(batch),
                // The reading thread's "still waiting" marks: keep waiting until our own
                // deadline.
                Ok(Err(SourceError::Timeout { .. })) => continue,
                Ok(Err(e)) => return Err(e),
                Err(RecvTimeoutError::Timeout) => {
                    return Err(SourceError::Timeout {
                        waited: timeout,
                        last_error: "replay has sent no batch to the prefetch thread yet".into(),
                    })
                }
                // Only after a panic: a source error is sent before the thread ends.
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(SourceError::Setup(
                        "the batch prefetch thread has stopped".into(),
                    ))
                }
            }
        }
    }

    fn recycle(&mut self, batch: Batch) {
        if let Some(free) = &self.free {
            // Cannot fail while the thread runs: there are only `buffers` batches.
            let _ = free.try_send(batch);
        }
    }
}

impl Drop for Prefetcher {
    fn drop(&mut self) {
        // Closing both queues ends the thread within one read timeout.
        self.free.take();
        self.ready.take();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;
    use std::sync::{Arc, Mutex};

    /// What the scripted source does on each call.
    enum Step {
        /// A batch whose `b` is this number.
        Batch(usize),
        /// Waits the timeout out, as a source whose replay has nothing to sample.
        Nothing,
        Fail,
    }

    struct Scripted {
        steps: VecDeque<Step>,
        calls: Arc<Mutex<usize>>,
    }

    impl BatchSource for Scripted {
        fn next_batch_into(
            &mut self,
            out: &mut Batch,
            timeout: Duration,
        ) -> Result<(), SourceError> {
            *self.calls.lock().unwrap() += 1;
            match self.steps.pop_front() {
                Some(Step::Batch(b)) => {
                    *out = Batch::zeros(b, 1, 0, 1);
                    Ok(())
                }
                Some(Step::Fail) => Err(SourceError::Refused("table gone".into())),
                Some(Step::Nothing) | None => {
                    std::thread::sleep(timeout.min(Duration::from_millis(50)));
                    Err(SourceError::Timeout {
                        waited: timeout,
                        last_error: "empty".into(),
                    })
                }
            }
        }
    }

    fn source(steps: Vec<Step>) -> (Box<dyn BatchSource>, Arc<Mutex<usize>>) {
        let calls = Arc::new(Mutex::new(0));
        let source = Scripted {
            steps: steps.into(),
            calls: calls.clone(),
        };
        (Box::new(source), calls)
    }

    #[test]
    fn batches_come_in_order_across_waits_and_a_source_error_reaches_the_learner() {
        use Step::*;
        let (src, _) = source(vec![Batch(1), Nothing, Nothing, Batch(2), Batch(3), Fail]);
        let mut prefetch = Prefetcher::start(src, 2);
        let wait = Duration::from_secs(5);
        for want in 1..=3 {
            let batch = prefetch.next(wait).unwrap();
            assert_eq!(batch.b, want);
            prefetch.recycle(batch);
        }
        let e = prefetch.next(wait).unwrap_err();
        assert!(
            matches!(e, SourceError::Refused(ref m) if m == "table gone"),
            "{e}"
        );
    }

    #[test]
    fn a_source_with_nothing_is_a_timeout_and_the_next_batch_still_arrives() {
        use Step::*;
        let (src, _) = source(vec![Nothing, Nothing, Nothing, Nothing, Batch(7)]);
        let mut prefetch = Prefetcher::start(src, 2);
        let e = prefetch.next(Duration::from_millis(20)).unwrap_err();
        assert!(matches!(e, SourceError::Timeout { .. }), "{e}");
        let batch = prefetch.next(Duration::from_secs(5)).unwrap();
        assert_eq!(batch.b, 7);
    }

    #[test]
    fn the_thread_reads_one_batch_ahead_and_no_further_while_the_learner_holds_one() {
        let (src, calls) = source((1..=10).map(Step::Batch).collect());
        let mut prefetch = Prefetcher::start(src, 2);
        let held = prefetch.next(Duration::from_secs(5)).unwrap();
        assert_eq!(held.b, 1);
        // Buffer 2 is filled and waits in the ready queue; no third buffer exists.
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(*calls.lock().unwrap(), 2);
        prefetch.recycle(held);
        assert_eq!(prefetch.next(Duration::from_secs(5)).unwrap().b, 2);
        drop(prefetch);
    }

    #[test]
    fn inline_reads_on_the_callers_thread_and_reports_timeouts() {
        use Step::*;
        let (src, calls) = source(vec![Nothing, Batch(4)]);
        let mut inline = Inline::new(src);
        assert!(matches!(
            inline.next(Duration::from_millis(10)),
            Err(SourceError::Timeout { .. })
        ));
        assert_eq!(inline.next(Duration::from_millis(10)).unwrap().b, 4);
        assert_eq!(*calls.lock().unwrap(), 2);
    }
}
