//! Which commands from the link the vehicle passes on, as pure rules with
//! their reasons (like the filter's fail-safe rules).
//!
//! The pilot's deadman crosses the link, so the vehicle must never act on a
//! command the pilot did not just give: one that is old by the pilot's own
//! stamp (mapped into the vehicle's clock, [`crate::clock`]), one it has
//! seen already (a link that reconnects and delivers what it held), or one
//! of a ground session that a newer one replaced. What the gate refuses is
//! counted by reason; what it passes keeps the pilot's stamp, so the
//! filter's command timeout judges its age, not its arrival.

use crate::clock::ClockMap;
use crate::wire::LinkCommand;

/// Why a command was not passed on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// No clock probe in the window: its stamp cannot be judged.
    NoClock,
    /// Older than the gate's maximum age by the pilot's stamp.
    Late,
    /// Its seq is not above the last one passed in its session.
    Replayed,
    /// A session a newer one replaced.
    OldSession,
}

impl Refusal {
    /// Every refusal, in stats order.
    pub const ALL: [Refusal; 4] = [
        Refusal::NoClock,
        Refusal::Late,
        Refusal::Replayed,
        Refusal::OldSession,
    ];

    /// The stats key.
    pub fn as_str(self) -> &'static str {
        match self {
            Refusal::NoClock => "no_clock",
            Refusal::Late => "late",
            Refusal::Replayed => "replayed",
            Refusal::OldSession => "old_session",
        }
    }
}

/// Sessions remembered as replaced.
const RETIRED: usize = 8;

/// The vehicle's command gate.
#[derive(Debug, Clone)]
pub struct CommandGate {
    max_age_ns: u64,
    session: Option<u64>,
    last_seq: u64,
    retired: [Option<u64>; RETIRED],
    next_retired: usize,
    refused: [u64; 4],
}

impl CommandGate {
    /// A gate passing commands at most `max_age_ns` old.
    pub fn new(max_age_ns: u64) -> Self {
        Self {
            max_age_ns,
            session: None,
            last_seq: 0,
            retired: [None; RETIRED],
            next_retired: 0,
            refused: [0; 4],
        }
    }

    /// Judges `cmd`, arrived at local `now_ns`: `Ok(stamp)` with its
    /// stamp in local time, or why not (counted). A fresh command of a new
    /// session replaces the current session, which is then refused.
    pub fn admit(
        &mut self,
        cmd: &LinkCommand,
        clock: &ClockMap,
        now_ns: u64,
    ) -> Result<u64, Refusal> {
        let verdict = self.judge(cmd, clock, now_ns);
        if let Err(r) = verdict {
            self.refused[r as usize] += 1;
        }
        verdict
    }

    fn judge(&mut self, cmd: &LinkCommand, clock: &ClockMap, now_ns: u64) -> Result<u64, Refusal> {
        let stamp = clock
            .to_local(cmd.stamp_taken_ns, now_ns)
            .ok_or(Refusal::NoClock)?;
        if self.retired.contains(&Some(cmd.session)) {
            return Err(Refusal::OldSession);
        }
        if now_ns - stamp > self.max_age_ns {
            return Err(Refusal::Late);
        }
        match self.session {
            Some(s) if s == cmd.session => {
                if cmd.seq <= self.last_seq {
                    return Err(Refusal::Replayed);
                }
            }
            Some(old) => {
                self.retired[self.next_retired] = Some(old);
                self.next_retired = (self.next_retired + 1) % RETIRED;
                self.session = Some(cmd.session);
            }
            None => self.session = Some(cmd.session),
        }
        self.last_seq = cmd.seq;
        Ok(stamp)
    }

    /// Refusals so far of `reason`.
    pub fn refused(&self, reason: Refusal) -> u64 {
        self.refused[reason as usize]
    }

    /// The session passed last.
    pub fn session(&self) -> Option<u64> {
        self.session
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn cmd(session: u64, seq: u64, stamp: u64) -> LinkCommand {
        LinkCommand {
            session,
            seq,
            stamp_taken_ns: stamp,
            v_in: [1.0, 0.0, 0.0],
            yaw_rate: 0.0,
            flags: 1,
        }
    }

    /// A clock whose remote runs 5 s behind local, known to 1 ms.
    fn clock() -> ClockMap {
        let mut c = ClockMap::new(u64::MAX);
        c.add(10_000 * MS, 5_000 * MS, 10_001 * MS);
        c
    }

    #[test]
    fn fresh_commands_pass_with_the_pilots_stamp_in_local_time() {
        let mut g = CommandGate::new(200 * MS);
        let now = 20_000 * MS;
        // Taken 50 ms ago in remote time.
        let stamp = g.admit(&cmd(1, 0, 15_000 * MS - 50 * MS), &clock(), now);
        assert_eq!(stamp, Ok(now - 50 * MS));
    }

    #[test]
    fn without_a_clock_nothing_passes() {
        let mut g = CommandGate::new(200 * MS);
        let r = g.admit(&cmd(1, 0, 0), &ClockMap::new(1), 5);
        assert_eq!(r, Err(Refusal::NoClock));
        assert_eq!(g.refused(Refusal::NoClock), 1);
    }

    #[test]
    fn late_commands_are_judged_by_the_pilots_stamp_not_their_arrival() {
        let mut g = CommandGate::new(200 * MS);
        let now = 20_000 * MS;
        let r = g.admit(&cmd(1, 0, 15_000 * MS - 250 * MS), &clock(), now);
        assert_eq!(r, Err(Refusal::Late));
        assert_eq!(g.refused(Refusal::Late), 1);
    }

    #[test]
    fn nothing_is_passed_twice_nor_out_of_order() {
        let mut g = CommandGate::new(200 * MS);
        let now = 20_000 * MS;
        let t = 15_000 * MS - 10 * MS;
        assert!(g.admit(&cmd(1, 5, t), &clock(), now).is_ok());
        assert_eq!(
            g.admit(&cmd(1, 5, t), &clock(), now),
            Err(Refusal::Replayed)
        );
        assert_eq!(
            g.admit(&cmd(1, 4, t), &clock(), now),
            Err(Refusal::Replayed)
        );
        assert!(g.admit(&cmd(1, 6, t), &clock(), now).is_ok());
    }

    #[test]
    fn a_new_session_replaces_the_old_one_for_good() {
        let mut g = CommandGate::new(200 * MS);
        let now = 20_000 * MS;
        let t = 15_000 * MS - 10 * MS;
        assert!(g.admit(&cmd(1, 100, t), &clock(), now).is_ok());
        // The ground bridge restarted: seq from 0 again, a new session.
        assert!(g.admit(&cmd(2, 0, t), &clock(), now).is_ok());
        assert_eq!(g.session(), Some(2));
        assert_eq!(
            g.admit(&cmd(1, 101, t), &clock(), now),
            Err(Refusal::OldSession)
        );
        assert_eq!(g.refused(Refusal::OldSession), 1);
    }
}
