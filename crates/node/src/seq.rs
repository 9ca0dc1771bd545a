//! Loss is measured, not assumed: every payload carries a per-publisher `seq`
//! and subscribers count the gaps.

/// Counters of one subscription.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqStats {
    /// Samples received.
    pub received: u64,
    /// Samples never received: the sum of the gaps in `seq`.
    pub lost: u64,
    /// Samples whose `seq` was below the expected one (duplicates or
    /// reordering; not a restart).
    pub out_of_order: u64,
    /// Times the stream started over: `seq` back at 0, or a different
    /// publisher took over.
    pub restarts: u64,
}

/// What one observed `seq` meant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqEvent {
    /// The first sample seen (a late joiner does not count earlier samples
    /// as lost).
    First,
    /// Exactly the expected `seq`.
    InOrder,
    /// `lost` samples were skipped before this one.
    Gap {
        /// How many.
        lost: u64,
    },
    /// The stream started over (publisher restarted or replaced).
    Restart,
    /// `seq` below the expected one, not 0: a duplicate or reordered sample.
    OutOfOrder,
}

/// Counts received, lost, out-of-order samples and restarts of one stream
/// from their `seq`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqTracker {
    stats: SeqStats,
    next_expected: Option<u64>,
}

impl SeqTracker {
    /// A tracker that has seen nothing.
    pub const fn new() -> Self {
        Self {
            stats: SeqStats {
                received: 0,
                lost: 0,
                out_of_order: 0,
                restarts: 0,
            },
            next_expected: None,
        }
    }

    /// Accounts for one received sample with this `seq`.
    pub fn observe(&mut self, seq: u64) -> SeqEvent {
        self.stats.received += 1;
        let event = match self.next_expected {
            None => SeqEvent::First,
            Some(expected) if seq == expected => SeqEvent::InOrder,
            Some(expected) if seq > expected => {
                let lost = seq - expected;
                self.stats.lost += lost;
                SeqEvent::Gap { lost }
            }
            Some(_) if seq == 0 => {
                self.stats.restarts += 1;
                SeqEvent::Restart
            }
            Some(_) => {
                self.stats.out_of_order += 1;
                return SeqEvent::OutOfOrder;
            }
        };
        self.next_expected = Some(seq.wrapping_add(1));
        event
    }

    /// Accounts for a sample from a different publisher than the previous
    /// one: a restart, whatever its `seq` (the new publisher's numbering has
    /// nothing to do with the old one's).
    pub fn observe_new_source(&mut self, seq: u64) -> SeqEvent {
        if self.next_expected.is_none() {
            return self.observe(seq);
        }
        self.stats.received += 1;
        self.stats.restarts += 1;
        self.next_expected = Some(seq.wrapping_add(1));
        SeqEvent::Restart
    }

    /// The counters so far.
    pub const fn stats(&self) -> SeqStats {
        self.stats
    }

    /// The `seq` the next in-order sample will have, once one was seen.
    pub const fn next_expected(&self) -> Option<u64> {
        self.next_expected
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_order_stream_loses_nothing() {
        let mut t = SeqTracker::new();
        assert_eq!(t.observe(0), SeqEvent::First);
        for seq in 1..100 {
            assert_eq!(t.observe(seq), SeqEvent::InOrder);
        }
        assert_eq!(
            t.stats(),
            SeqStats {
                received: 100,
                ..Default::default()
            }
        );
    }

    #[test]
    fn late_joiner_does_not_count_earlier_samples() {
        let mut t = SeqTracker::new();
        assert_eq!(t.observe(1000), SeqEvent::First);
        assert_eq!(t.observe(1001), SeqEvent::InOrder);
        assert_eq!(t.stats().lost, 0);
    }

    #[test]
    fn gaps_are_summed() {
        let mut t = SeqTracker::new();
        t.observe(0);
        assert_eq!(t.observe(3), SeqEvent::Gap { lost: 2 });
        assert_eq!(t.observe(4), SeqEvent::InOrder);
        assert_eq!(t.observe(10), SeqEvent::Gap { lost: 5 });
        assert_eq!(t.stats().lost, 7);
        assert_eq!(t.stats().received, 4);
    }

    #[test]
    fn seq_back_at_zero_is_a_restart_not_loss() {
        let mut t = SeqTracker::new();
        for seq in 0..5 {
            t.observe(seq);
        }
        assert_eq!(t.observe(0), SeqEvent::Restart);
        assert_eq!(t.observe(1), SeqEvent::InOrder);
        let s = t.stats();
        assert_eq!((s.restarts, s.lost, s.out_of_order), (1, 0, 0));
    }

    #[test]
    fn duplicates_and_reordering_do_not_move_the_expectation() {
        let mut t = SeqTracker::new();
        t.observe(0);
        t.observe(1);
        t.observe(2);
        assert_eq!(t.observe(2), SeqEvent::OutOfOrder);
        assert_eq!(t.observe(1), SeqEvent::OutOfOrder);
        assert_eq!(t.observe(3), SeqEvent::InOrder);
        let s = t.stats();
        assert_eq!((s.out_of_order, s.lost, s.received), (2, 0, 6));
    }

    #[test]
    fn new_source_restarts_at_its_seq() {
        let mut t = SeqTracker::new();
        t.observe(0);
        t.observe(1);
        assert_eq!(t.observe_new_source(7), SeqEvent::Restart);
        assert_eq!(t.observe(8), SeqEvent::InOrder);
        assert_eq!(t.stats().restarts, 1);
        assert_eq!(t.stats().lost, 0);
        let mut fresh = SeqTracker::new();
        assert_eq!(fresh.observe_new_source(5), SeqEvent::First);
    }
}
