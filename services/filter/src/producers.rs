//! One vehicle, one filter: the single-producer rule (docs/reliability.md,
//! "a second producer in the domain").
//!
//! `vehicle/state` has one producer (the vehicle), `filter/reference` one
//! (this filter), `operator/command` one unless the stack says otherwise
//! (`--command-publishers`). The contract still gives each topic two
//! publisher slots, so a publisher of a killed process, whose slot iceoryx2
//! frees only at dead-node cleanup, never keeps its replacement from
//! starting. A second *live* publisher is another vehicle, filter or pilot
//! in the domain: a filter that went on would compute references from two
//! vehicles' states in turn, so it brakes (`SecondProducer`) and says which
//! topic and how many publishers, until only one is left.
//!
//! The counts come from iceoryx2's own dynamic service config (every
//! publisher port of the topic, read without allocating); a count above the
//! limit is confirmed only after iceoryx2's dead-node cleanup, so a dead
//! process's port does not count. The decisions are pure, here; the service
//! reads the counts and runs the cleanup.

use sepf_msgs::{FILTER_REFERENCE, OPERATOR_COMMAND, VEHICLE_STATE};

/// How many publishers each single-producer topic has now (the filter's
/// own `filter/reference` publisher included).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PublisherCounts {
    /// `vehicle/state`.
    pub state: usize,
    /// `operator/command`.
    pub command: usize,
    /// `filter/reference`.
    pub reference: usize,
}

/// How many live publishers each topic may have.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProducerLimits {
    /// `vehicle/state`: one vehicle.
    pub state: usize,
    /// `operator/command`: one pilot, unless the stack allows more.
    pub command: usize,
    /// `filter/reference`: this filter.
    pub reference: usize,
}

impl ProducerLimits {
    /// One producer per topic, `command` pilots.
    pub const fn with_command_publishers(command: usize) -> Self {
        Self {
            state: 1,
            command,
            reference: 1,
        }
    }
}

/// A topic with more publishers than it may have.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Excess {
    /// The topic.
    pub topic: &'static str,
    /// How many publishers it has.
    pub publishers: usize,
    /// How many it may have.
    pub allowed: usize,
}

impl std::fmt::Display for Excess {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} has {} live publishers (allowed {}): another stack or a process started by \
             hand publishes into this domain",
            self.topic, self.publishers, self.allowed
        )
    }
}

/// The first topic (state, reference, command) over its limit, if any.
pub fn excess(counts: PublisherCounts, limits: ProducerLimits) -> Option<Excess> {
    [
        (VEHICLE_STATE.service, counts.state, limits.state),
        (FILTER_REFERENCE.service, counts.reference, limits.reference),
        (OPERATOR_COMMAND.service, counts.command, limits.command),
    ]
    .into_iter()
    .find(|&(_, publishers, allowed)| publishers > allowed)
    .map(|(topic, publishers, allowed)| Excess {
        topic,
        publishers,
        allowed,
    })
}

/// What the service does after reading the counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProducerAction {
    /// Every topic within its limit.
    Fly,
    /// Over a limit, not confirmed lately: run iceoryx2's dead-node cleanup,
    /// count again and [`ProducerGuard::confirm`].
    CleanUpAndRecount,
    /// A second live producer, confirmed: brake.
    Brake(Excess),
}

/// Confirms an excess through a dead-node cleanup at most once per
/// `recheck_ns` while it lasts, and remembers it in between.
#[derive(Debug, Clone, Copy)]
pub struct ProducerGuard {
    confirmed: Option<Excess>,
    checked_ns: Option<u64>,
    recheck_ns: u64,
}

impl ProducerGuard {
    /// A guard that re-confirms a lasting excess every `recheck_ns`.
    pub const fn new(recheck_ns: u64) -> Self {
        Self {
            confirmed: None,
            checked_ns: None,
            recheck_ns,
        }
    }

    /// The action for `excess` (as counted now) at `now_ns`.
    pub fn decide(&mut self, excess: Option<Excess>, now_ns: u64) -> ProducerAction {
        let Some(excess) = excess else {
            self.confirmed = None;
            return ProducerAction::Fly;
        };
        let recent = self
            .checked_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < self.recheck_ns);
        match self.confirmed {
            Some(_) if recent => {
                self.confirmed = Some(excess);
                ProducerAction::Brake(excess)
            }
            _ => ProducerAction::CleanUpAndRecount,
        }
    }

    /// Records the count after a dead-node cleanup at `now_ns`: the excess
    /// that remains is a live one (brake), none means the extra publisher
    /// was dead (fly).
    pub fn confirm(&mut self, excess: Option<Excess>, now_ns: u64) -> ProducerAction {
        self.checked_ns = Some(now_ns);
        self.confirmed = excess;
        excess.map_or(ProducerAction::Fly, ProducerAction::Brake)
    }

    /// The confirmed excess in force, if any.
    pub fn confirmed(&self) -> Option<Excess> {
        self.confirmed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: ProducerLimits = ProducerLimits::with_command_publishers(1);
    const ONE_EACH: PublisherCounts = PublisherCounts {
        state: 1,
        command: 1,
        reference: 1,
    };

    #[test]
    fn one_producer_each_is_within_the_limits() {
        assert_eq!(excess(ONE_EACH, LIMITS), None);
        // Nobody there yet is no excess either.
        let none = PublisherCounts {
            state: 0,
            command: 0,
            reference: 1,
        };
        assert_eq!(excess(none, LIMITS), None);
    }

    #[test]
    fn a_second_vehicle_is_named_first() {
        let two = PublisherCounts {
            state: 2,
            command: 2,
            ..ONE_EACH
        };
        let e = excess(two, LIMITS).unwrap();
        assert_eq!((e.topic, e.publishers, e.allowed), ("vehicle/state", 2, 1));
        assert!(e
            .to_string()
            .contains("vehicle/state has 2 live publishers"));
        let filters = PublisherCounts {
            reference: 2,
            ..ONE_EACH
        };
        assert_eq!(excess(filters, LIMITS).unwrap().topic, "filter/reference");
    }

    #[test]
    fn a_stack_may_allow_several_pilots() {
        let pilots = PublisherCounts {
            command: 2,
            ..ONE_EACH
        };
        assert_eq!(excess(pilots, LIMITS).unwrap().topic, "operator/command");
        assert_eq!(
            excess(pilots, ProducerLimits::with_command_publishers(2)),
            None
        );
    }

    #[test]
    fn an_excess_is_confirmed_by_a_cleanup_before_braking() {
        let mut guard = ProducerGuard::new(1_000);
        let e = excess(
            PublisherCounts {
                state: 2,
                ..ONE_EACH
            },
            LIMITS,
        );
        assert_eq!(guard.decide(e, 10), ProducerAction::CleanUpAndRecount);
        // The other publisher was a dead process's: gone after the cleanup.
        assert_eq!(guard.confirm(None, 10), ProducerAction::Fly);
        assert_eq!(guard.decide(None, 20), ProducerAction::Fly);
        // A live one stays: brake, and keep braking without a cleanup on
        // every cycle until the recheck is due.
        assert_eq!(guard.decide(e, 30), ProducerAction::CleanUpAndRecount);
        assert_eq!(guard.confirm(e, 30), ProducerAction::Brake(e.unwrap()));
        assert_eq!(guard.decide(e, 500), ProducerAction::Brake(e.unwrap()));
        assert_eq!(guard.decide(e, 1_030), ProducerAction::CleanUpAndRecount);
        assert_eq!(guard.confirmed(), e);
    }

    #[test]
    fn braking_ends_when_the_second_producer_leaves() {
        let mut guard = ProducerGuard::new(1_000);
        let e = excess(
            PublisherCounts {
                reference: 2,
                ..ONE_EACH
            },
            LIMITS,
        );
        assert_eq!(guard.decide(e, 0), ProducerAction::CleanUpAndRecount);
        assert_eq!(guard.confirm(e, 0), ProducerAction::Brake(e.unwrap()));
        // Its port left cleanly: the count is back at once.
        assert_eq!(guard.decide(None, 100), ProducerAction::Fly);
        assert_eq!(guard.confirmed(), None);
        // A new excess later is confirmed afresh, even within the recheck.
        assert_eq!(guard.decide(e, 200), ProducerAction::CleanUpAndRecount);
    }
}
