//! The set of (actor id, sequence number) pairs a table has accepted.
//!
//! Why this exists: an actor that lost an acknowledgement resends the chunk; replay must
//! recognise it and drop it (reporting `Duplicate`) so retries never duplicate data, and an
//! actor that restarts asks for the highest sequence number replay holds to resume after it.
//! Evicted chunks stay in the set: a retry of an old chunk is still a duplicate.
//!
//! Sequence numbers of one actor are mostly contiguous, so each actor's set is stored as
//! disjoint inclusive ranges; memory grows with the number of gaps, not of chunks.

use std::collections::{BTreeMap, HashMap};

#[derive(Debug, Default)]
pub struct SequenceSet {
    /// actor id -> (range start -> range end, inclusive), ranges disjoint and non-adjacent.
    by_actor: HashMap<u64, BTreeMap<u64, u64>>,
}

impl SequenceSet {
    pub fn contains(&self, actor_id: u64, sequence: u64) -> bool {
        self.by_actor
            .get(&actor_id)
            .and_then(|ranges| ranges.range(..=sequence).next_back())
            .is_some_and(|(_, &end)| sequence <= end)
    }

    /// Adds `sequence`; returns false if it was already present.
    pub fn insert(&mut self, actor_id: u64, sequence: u64) -> bool {
        if self.contains(actor_id, sequence) {
            return false;
        }
        let ranges = self.by_actor.entry(actor_id).or_default();
        let joins_previous = ranges
            .range(..sequence)
            .next_back()
            .filter(|(_, &end)| end.checked_add(1) == Some(sequence))
            .map(|(&start, _)| start);
        let next_start = sequence.checked_add(1);
        let joins_next = next_start.and_then(|n| ranges.get(&n).copied());
        let start = joins_previous.unwrap_or(sequence);
        let end = match joins_next {
            Some(end) => {
                ranges.remove(&(sequence + 1));
                end
            }
            None => sequence,
        };
        ranges.insert(start, end);
        true
    }

    /// The highest sequence number accepted from `actor_id`, if any.
    pub fn max(&self, actor_id: u64) -> Option<u64> {
        self.by_actor
            .get(&actor_id)
            .and_then(|r| r.values().next_back().copied())
    }

    /// Number of stored ranges (a measure of fragmentation; used in tests).
    #[cfg(test)]
    fn ranges(&self, actor_id: u64) -> usize {
        self.by_actor.get(&actor_id).map_or(0, |r| r.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contiguous_sequences_collapse_into_one_range_and_gaps_are_remembered() {
        let mut set = SequenceSet::default();
        for s in [0, 1, 2, 5, 6, 4] {
            assert!(set.insert(9, s));
        }
        assert_eq!(set.ranges(9), 2); // [0,2] and [4,6]
        assert!(!set.contains(9, 3));
        assert!(set.insert(9, 3));
        assert_eq!(set.ranges(9), 1);
        for s in 0..=6 {
            assert!(set.contains(9, s));
            assert!(!set.insert(9, s), "{s} is a duplicate");
        }
        assert!(!set.contains(9, 7));
        assert!(!set.contains(8, 0), "actors are separate");
        assert_eq!(set.max(9), Some(6));
        assert_eq!(set.max(8), None);
    }

    #[test]
    fn extreme_sequence_numbers_do_not_overflow() {
        let mut set = SequenceSet::default();
        assert!(set.insert(1, u64::MAX));
        assert!(set.insert(1, u64::MAX - 1));
        assert!(set.insert(1, 0));
        assert_eq!(set.ranges(1), 2);
        assert_eq!(set.max(1), Some(u64::MAX));
    }
}
