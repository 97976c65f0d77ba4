//! The set of (actor id, sequence number) pairs a table has accepted.
//!
//! Why this exists: an actor that lost an acknowledgement resends the chunk; replay must
//! recognise it and drop it (reporting `Duplicate`) so retries never duplicate data, and an
//! actor that restarts asks for the highest sequence number replay holds to resume after it.
//! Evicted chunks stay in the set: a retry of an old chunk is still a duplicate.
//!
//! An insert must also move its actor forward ([`SequenceSet::check_next`]): a sequence number
//! more than [`MAX_SEQUENCE_STEP`] past the actor's highest (a jump), past `u64::MAX` (a wrap),
//! or more than [`MAX_SEQUENCE_STEP`] below it and never stored is refused. An honest actor
//! numbers its chunks 0, 1, 2, ... and re-sends what was not acknowledged. Gaps below the
//! highest appear where a chunk was rejected, and where a chunk was lost in flight while a
//! later one got through: an shm chunk sent just as replay was killed goes nowhere, while the
//! next one reaches the restarted replay on the same service. The lost one is re-sent and must
//! be able to fill its gap, so a number within [`MAX_SEQUENCE_STEP`] below the highest is
//! taken. Without the rule a forged `sequence = u64::MAX` under a real actor's id would make
//! that actor's next chunks look like duplicates (issue 15); since then an actor's credential
//! names its id, so only the actor itself can number its chunks.
//!
//! Sequence numbers of one actor are mostly contiguous, so each actor's set is stored as
//! disjoint inclusive ranges; memory grows with the number of gaps, not of chunks.

use std::collections::{BTreeMap, HashMap};

/// How far past an actor's highest stored sequence number its next chunk may be, and how far
/// below it a never-stored chunk may fill a gap: room for chunks rejected or lost in flight on
/// the way (a window of at most a few in-flight chunks), not for a client that makes its
/// numbers up.
pub const MAX_SEQUENCE_STEP: u64 = 1024;

/// Why a chunk's sequence number does not follow its actor's (see the module doc).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SequenceRefusal {
    /// More than [`MAX_SEQUENCE_STEP`] below the highest stored number, and not stored itself.
    Backwards { highest: u64 },
    /// More than [`MAX_SEQUENCE_STEP`] past the highest stored number (or past 0 for an
    /// actor with nothing stored).
    Jump { highest: Option<u64> },
    /// The actor's highest stored number is `u64::MAX`: nothing can follow it.
    Wrapped,
}

impl std::fmt::Display for SequenceRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SequenceRefusal::Backwards { highest } => write!(
                f,
                "it is more than {MAX_SEQUENCE_STEP} below this actor's highest stored sequence \
                 number {highest} and was never stored; an actor's sequence numbers must increase \
                 (only a re-sent chunk within {MAX_SEQUENCE_STEP} below the highest fills a gap)"
            ),
            SequenceRefusal::Jump {
                highest: Some(highest),
            } => write!(
                f,
                "it jumps more than {MAX_SEQUENCE_STEP} past this actor's highest stored sequence \
                 number {highest}; an actor numbers its chunks one after another"
            ),
            SequenceRefusal::Jump { highest: None } => write!(
                f,
                "replay holds nothing from this actor, and a new actor's first sequence number is \
                 at most {MAX_SEQUENCE_STEP} (an actor starts at 0)"
            ),
            SequenceRefusal::Wrapped => write!(
                f,
                "this actor's highest stored sequence number is u64::MAX; its numbers cannot wrap"
            ),
        }
    }
}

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

    /// Whether a new (not stored) `sequence` may follow what `actor_id` has stored.
    pub fn check_next(&self, actor_id: u64, sequence: u64) -> Result<(), SequenceRefusal> {
        match self.max(actor_id) {
            None if sequence <= MAX_SEQUENCE_STEP => Ok(()),
            None => Err(SequenceRefusal::Jump { highest: None }),
            Some(u64::MAX) => Err(SequenceRefusal::Wrapped),
            Some(highest) if sequence < highest && highest - sequence > MAX_SEQUENCE_STEP => {
                Err(SequenceRefusal::Backwards { highest })
            }
            Some(highest) if sequence < highest => Ok(()),
            Some(highest) if sequence - highest > MAX_SEQUENCE_STEP => Err(SequenceRefusal::Jump {
                highest: Some(highest),
            }),
            Some(_) => Ok(()),
        }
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

    /// The highest actor id anything was accepted from, if any.
    pub fn max_actor_id(&self) -> Option<u64> {
        self.by_actor.keys().max().copied()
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
    fn a_new_sequence_number_must_move_its_actor_forward_by_a_bounded_step() {
        let mut set = SequenceSet::default();
        assert_eq!(set.check_next(1, 0), Ok(()));
        assert_eq!(set.check_next(1, MAX_SEQUENCE_STEP), Ok(()));
        assert_eq!(
            set.check_next(1, MAX_SEQUENCE_STEP + 1),
            Err(SequenceRefusal::Jump { highest: None })
        );
        assert_eq!(
            set.check_next(1, u64::MAX),
            Err(SequenceRefusal::Jump { highest: None })
        );
        for s in [0, 1, 2, 4] {
            set.check_next(1, s).unwrap();
            set.insert(1, s);
        }
        assert_eq!(set.check_next(1, 5), Ok(()));
        assert_eq!(set.check_next(1, 4 + MAX_SEQUENCE_STEP), Ok(()));
        assert_eq!(
            set.check_next(1, 5 + MAX_SEQUENCE_STEP),
            Err(SequenceRefusal::Jump { highest: Some(4) })
        );
        assert_eq!(
            set.check_next(1, u64::MAX),
            Err(SequenceRefusal::Jump { highest: Some(4) })
        );
        // A gap below the highest (a chunk rejected, or lost in flight while a later one got
        // through) may be filled by a re-send, within the window.
        assert_eq!(set.check_next(1, 3), Ok(()));
        set.insert(1, 3);
        set.insert(1, 2000);
        assert_eq!(set.check_next(1, 2000 - MAX_SEQUENCE_STEP), Ok(()));
        assert_eq!(
            set.check_next(1, 1999 - MAX_SEQUENCE_STEP),
            Err(SequenceRefusal::Backwards { highest: 2000 })
        );
        assert_eq!(
            set.check_next(1, 5),
            Err(SequenceRefusal::Backwards { highest: 2000 })
        );
        assert_eq!(set.check_next(2, 0), Ok(()), "actors are separate");
        // A set read back from an old log may hold u64::MAX: nothing may follow it.
        let mut wrapped = SequenceSet::default();
        wrapped.insert(4, u64::MAX);
        assert_eq!(wrapped.check_next(4, 0), Err(SequenceRefusal::Wrapped));
        assert_eq!(
            wrapped.check_next(4, u64::MAX - 1),
            Err(SequenceRefusal::Wrapped)
        );
        for refusal in [
            SequenceRefusal::Backwards { highest: 4 },
            SequenceRefusal::Jump { highest: Some(4) },
            SequenceRefusal::Jump { highest: None },
            SequenceRefusal::Wrapped,
        ] {
            assert!(refusal.to_string().contains("sequence number"), "{refusal}");
        }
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
