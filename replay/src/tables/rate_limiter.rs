//! Rate limiters: how far sampling may run ahead of, or fall behind, inserting.
//!
//! Why this exists: the train ratio (replayed steps per environment step, DESIGN.md section 5)
//! is what makes runs comparable across machines of different speed. Reverb enforces it in the
//! table, not in the learner, so a fast learner waits for data and fast actors wait for the
//! learner. This file holds that policy, apart from sampling and eviction.
//!
//! Unit: **steps** on both sides. Inserting a chunk of C steps counts C inserted steps;
//! sampling B sequences of T steps counts B x T sampled steps. `samples_per_insert` is
//! therefore sampled steps per inserted step, which is DreamerV3's train ratio.
//!
//! The limiter only answers and counts; the table holds it under its mutex and does the
//! waiting (a `Condvar` woken on every insert, sample and eviction).

/// Admission of inserts and samples.
pub trait RateLimiter: Send + std::fmt::Debug {
    /// Whether an insert of `steps` steps may proceed now.
    fn can_insert(&self, steps: u64) -> bool;
    /// Whether a sample of `steps` steps may proceed now.
    fn can_sample(&self, steps: u64) -> bool;
    /// An error message if a sample of `steps` steps could never be admitted, however long
    /// it waited (so a caller gets an error instead of a deadlock).
    fn check_sample_request(&self, steps: u64) -> Result<(), String>;
    fn on_insert(&mut self, steps: u64);
    fn on_sample(&mut self, steps: u64);
    fn on_evict(&mut self, steps: u64);
    /// Steps restored from the durable log on start: stored, but neither freshly inserted
    /// nor owed to the learner.
    fn on_recover(&mut self, steps: u64);
}

/// Reverb's `SampleToInsertRatio`, counted in steps.
///
/// With `offset = samples_per_insert * min_size_to_sample` and
/// `diff = inserted * samples_per_insert - sampled`, the table keeps
/// `offset - tolerance <= diff <= offset + tolerance` once `min_size_to_sample` steps are
/// stored:
/// - sampling waits while fewer than `min_size_to_sample` steps are stored, or while the
///   sample would take `diff` below `offset - tolerance` (the learner is too far ahead);
/// - inserting is free below `min_size_to_sample` stored steps, and otherwise waits while
///   `diff > offset + tolerance` (the actors are too far ahead).
///
/// One difference from Reverb: an insert is admitted when `diff` is within bounds *before*
/// it, so one chunk may overshoot the upper bound by `chunk steps x samples_per_insert`. A
/// chunk is indivisible and at train ratio 512 a 64-step chunk is worth 32768 sampled steps,
/// usually more than the tolerance; requiring it to fit would deadlock such a table. With
/// this rule the only request that can never proceed is a sample larger than
/// `2 x tolerance`, which [`RateLimiter::check_sample_request`] reports.
#[derive(Debug, Clone)]
pub struct SampleToInsertRatio {
    samples_per_insert: f64,
    min_size_to_sample: u64,
    tolerance: f64,
    inserted: u64,
    sampled: f64,
    size: u64,
}

impl SampleToInsertRatio {
    /// `samples_per_insert` > 0 and `tolerance` >= 0, both finite (checked by the config).
    pub fn new(samples_per_insert: f64, min_size_to_sample: u64, tolerance: f64) -> Self {
        debug_assert!(samples_per_insert.is_finite() && samples_per_insert > 0.0);
        debug_assert!(tolerance.is_finite() && tolerance >= 0.0);
        Self {
            samples_per_insert,
            min_size_to_sample,
            tolerance,
            inserted: 0,
            sampled: 0.0,
            size: 0,
        }
    }

    fn offset(&self) -> f64 {
        self.samples_per_insert * self.min_size_to_sample as f64
    }

    fn diff(&self) -> f64 {
        self.inserted as f64 * self.samples_per_insert - self.sampled
    }
}

impl RateLimiter for SampleToInsertRatio {
    fn can_insert(&self, _steps: u64) -> bool {
        self.size < self.min_size_to_sample || self.diff() <= self.offset() + self.tolerance
    }

    fn can_sample(&self, steps: u64) -> bool {
        self.size >= self.min_size_to_sample
            && self.diff() - steps as f64 >= self.offset() - self.tolerance
    }

    fn check_sample_request(&self, steps: u64) -> Result<(), String> {
        if steps as f64 > 2.0 * self.tolerance {
            return Err(format!(
                "a sample of {steps} steps can never fit a rate limiter tolerance of {} sampled steps; \
                 raise tolerance to at least {} or sample fewer steps",
                self.tolerance,
                steps.div_ceil(2)
            ));
        }
        Ok(())
    }

    fn on_insert(&mut self, steps: u64) {
        self.inserted += steps;
        self.size += steps;
    }

    fn on_sample(&mut self, steps: u64) {
        self.sampled += steps as f64;
    }

    fn on_evict(&mut self, steps: u64) {
        self.size = self.size.saturating_sub(steps);
    }

    /// Puts `diff` at its balanced value, as if the recovered steps had been inserted and
    /// sampled at exactly the target ratio; otherwise a restart with a full table would owe
    /// the learner `stored x samples_per_insert` sampled steps and block every actor.
    fn on_recover(&mut self, steps: u64) {
        self.inserted += steps;
        self.size += steps;
        let balanced = self.samples_per_insert * self.size.min(self.min_size_to_sample) as f64;
        self.sampled = self.inserted as f64 * self.samples_per_insert - balanced;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_wait_for_min_size_then_follow_the_ratio_within_tolerance() {
        // 4 sampled steps per inserted step; min size 8; tolerance 16 sampled steps.
        let mut limiter = SampleToInsertRatio::new(4.0, 8, 16.0);
        limiter.on_insert(4);
        assert!(!limiter.can_sample(1), "below min size");
        limiter.on_insert(4);
        // diff = 32, offset = 32: may sample down to diff 16.
        assert!(limiter.can_sample(16));
        assert!(!limiter.can_sample(17));
        limiter.on_sample(16);
        assert!(!limiter.can_sample(1));
        limiter.on_insert(4); // diff = 32
        assert!(limiter.can_sample(16));
    }

    #[test]
    fn inserts_wait_once_the_learner_is_more_than_tolerance_behind() {
        let mut limiter = SampleToInsertRatio::new(4.0, 8, 16.0);
        limiter.on_insert(8); // diff 32 = offset
        assert!(limiter.can_insert(4));
        limiter.on_insert(4); // diff 48 = offset + tolerance
        assert!(limiter.can_insert(4));
        limiter.on_insert(4); // diff 64: too far ahead
        assert!(!limiter.can_insert(4));
        limiter.on_sample(16); // diff 48
        assert!(limiter.can_insert(4));
    }

    #[test]
    fn recovered_steps_leave_the_limiter_balanced() {
        let mut limiter = SampleToInsertRatio::new(512.0, 100, 1000.0);
        limiter.on_recover(10_000);
        assert!(limiter.can_insert(64));
        assert!(limiter.can_sample(1000));
        assert!(!limiter.can_sample(1001));
    }

    #[test]
    fn a_sample_larger_than_twice_the_tolerance_is_refused_up_front() {
        let limiter = SampleToInsertRatio::new(4.0, 8, 16.0);
        assert!(limiter.check_sample_request(32).is_ok());
        let err = limiter.check_sample_request(33).unwrap_err();
        assert!(err.contains("at least 17"), "{err}");
    }
}
