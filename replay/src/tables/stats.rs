//! What a table reports about itself: sizes, counters, rejections and rates.
//!
//! Why this exists: the data plane's `Stats` call, the e2e test of the train ratio and a
//! person watching a run all need the same numbers; the table fills one [`TableStats`] under
//! its lock so they are consistent with each other.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Inserts refused, by reason. `duplicate` chunks are acknowledged (the data is stored) but
/// not stored twice; the others are errors returned to the sender.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Rejections {
    /// (actor id, sequence number) already accepted.
    pub duplicate: u64,
    /// Bytes that did not decode (bad magic, CRC mismatch, truncation, invalid values, ...).
    pub malformed: u64,
    /// Proprio or action size other than the table's, or more steps than the table can hold.
    pub wrong_shape: u64,
    /// The rate limiter did not admit the insert within the caller's timeout.
    pub rate_limited: u64,
    /// Sequence numbers that go backwards, jump or wrap ([`crate::sequences::SequenceRefusal`]).
    pub sequence: u64,
    /// Chunks whose header names another actor id than the one the sender's credential is
    /// bound to.
    pub foreign_actor: u64,
    /// Chunks dropped unstored because their sender hung up before they were admitted (none
    /// was acknowledged; a restarted sender continues from replay's last sequence).
    pub abandoned: u64,
}

/// A consistent snapshot of one table.
#[derive(Clone, Debug, PartialEq)]
pub struct TableStats {
    pub name: String,
    /// Stored steps, chunks and distinct (actor, env, episode id).
    pub steps: u64,
    pub chunks: u64,
    pub episodes: u64,
    /// Since this process opened the table (recovered chunks are counted apart).
    pub inserted_steps: u64,
    pub inserted_chunks: u64,
    pub recovered_steps: u64,
    pub recovered_chunks: u64,
    pub evicted_steps: u64,
    pub evicted_chunks: u64,
    /// Sampled steps count B x T per batch (the rate limiter's unit).
    pub sampled_steps: u64,
    pub sampled_sequences: u64,
    pub sampled_batches: u64,
    /// Sample requests the rate limiter did not admit within the caller's timeout.
    pub samples_rate_limited: u64,
    pub rejected: Rejections,
    /// Observed sampled steps per inserted step since open (0 before the first insert).
    pub samples_per_insert: f64,
    /// Steps per second over the last [`RATE_WINDOW`].
    pub insert_steps_per_sec: f64,
    pub sample_steps_per_sec: f64,
}

/// The window over which rates are measured.
pub const RATE_WINDOW: Duration = Duration::from_secs(10);
const RATE_RESOLUTION: Duration = Duration::from_millis(100);

/// A windowed rate of a growing counter: points of (time, running total), at most one per
/// [`RATE_RESOLUTION`], kept for [`RATE_WINDOW`] plus one older point as the baseline.
#[derive(Debug, Clone)]
pub(crate) struct RateMeter {
    points: VecDeque<(Instant, u64)>,
    total: u64,
}

impl RateMeter {
    pub(crate) fn new(now: Instant) -> Self {
        Self {
            points: VecDeque::from([(now, 0)]),
            total: 0,
        }
    }

    pub(crate) fn add(&mut self, amount: u64, now: Instant) {
        self.total += amount;
        let keeps_baseline = self.points.len() > 1;
        match self.points.back_mut() {
            Some((t, total)) if keeps_baseline && now.duration_since(*t) < RATE_RESOLUTION => {
                *total = self.total
            }
            _ => self.points.push_back((now, self.total)),
        }
        while self.points.len() > 2 && now.duration_since(self.points[1].0) > RATE_WINDOW {
            self.points.pop_front();
        }
    }

    /// Per second, from the oldest kept point to `now`.
    pub(crate) fn rate(&self, now: Instant) -> f64 {
        let (t0, total0) = self.points.front().copied().unwrap_or((now, 0));
        let seconds = now.duration_since(t0).as_secs_f64();
        if seconds <= 0.0 {
            0.0
        } else {
            (self.total - total0) as f64 / seconds
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_meter_measures_the_recent_window_not_the_lifetime() {
        let start = Instant::now();
        let mut meter = RateMeter::new(start);
        // 1000 per second for 20 s, then nothing for 5 s: the rate over the last ~10 s is
        // about half of 1000, while the lifetime average would be 800.
        for s in 1..=20 {
            meter.add(1000, start + Duration::from_secs(s));
        }
        let now = start + Duration::from_secs(25);
        meter.add(0, now);
        let rate = meter.rate(now);
        assert!((400.0..=600.0).contains(&rate), "rate {rate}");
        assert!(meter.points.len() <= 13);
    }
}
