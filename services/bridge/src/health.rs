//! The vehicle stack's health, as the ground station sees it: the vehicle
//! bridge forwards each vehicle process's newest `stack/health` beat (at
//! most [`FORWARD_EVERY_NS`] apart per process); the ground keeps a table
//! and says what changed: a process that appears, turns degraded or back,
//! stops, or falls silent.

use serde_json::{json, Value};

use sepf_msgs::{Heartbeat, HeartbeatState, HEARTBEAT_FLAG_DEGRADED, PROCESS_ID_LEN};

/// Processes tracked at most (a stack has a handful).
pub const MAX_PROCESSES: usize = 32;
/// How often one process's beat is forwarded at most.
pub const FORWARD_EVERY_NS: u64 = 500_000_000;

/// The vehicle side: the newest beat per process, and which are new.
#[derive(Debug, Clone)]
pub struct Latest {
    beats: Vec<(Heartbeat, bool)>,
}

impl Default for Latest {
    fn default() -> Self {
        Self {
            beats: Vec::with_capacity(MAX_PROCESSES),
        }
    }
}

impl Latest {
    /// Keeps `hb` as its process's newest (a table full of other
    /// processes drops it).
    pub fn keep(&mut self, hb: Heartbeat) {
        let id = hb.process_id;
        if let Some(slot) = self.beats.iter_mut().find(|(b, _)| b.process_id == id) {
            *slot = (hb, true);
        } else if self.beats.len() < MAX_PROCESSES {
            self.beats.push((hb, true));
        }
    }

    /// The beats not yet forwarded, marked forwarded.
    pub fn take_new(&mut self, mut each: impl FnMut(&Heartbeat)) {
        for (b, new) in self.beats.iter_mut().filter(|(_, n)| *n) {
            each(b);
            *new = false;
        }
    }
}

/// What changed for a vehicle process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Change {
    /// First seen.
    Appeared,
    /// Turned degraded.
    Degraded,
    /// No longer degraded.
    Recovered,
    /// Its last beat: leaving.
    Stopping,
    /// No beat for the silence limit.
    Silent,
    /// Beats again after silence.
    Back,
}

#[derive(Debug, Clone)]
struct Entry {
    id: [u8; PROCESS_ID_LEN],
    last_ns: u64,
    state: u32,
    degraded: bool,
    silent: bool,
}

impl Entry {
    fn name(&self) -> String {
        let len = self
            .id
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(PROCESS_ID_LEN);
        String::from_utf8_lossy(&self.id[..len]).into_owned()
    }
}

/// The ground side's table.
#[derive(Debug, Clone)]
pub struct HealthTable {
    entries: Vec<Entry>,
    silent_after_ns: u64,
}

impl HealthTable {
    /// A table calling a process silent after `silent_after_ns` without a
    /// beat.
    pub fn new(silent_after_ns: u64) -> Self {
        Self {
            entries: Vec::with_capacity(MAX_PROCESSES),
            silent_after_ns,
        }
    }

    /// Takes a beat received at local `now_ns`; calls `change` with the
    /// process name for what changed.
    pub fn beat(&mut self, hb: &Heartbeat, now_ns: u64, mut change: impl FnMut(&str, Change)) {
        let degraded = hb.flags & HEARTBEAT_FLAG_DEGRADED != 0;
        let i = match self.entries.iter().position(|e| e.id == hb.process_id) {
            Some(i) => i,
            None if self.entries.len() < MAX_PROCESSES => {
                self.entries.push(Entry {
                    id: hb.process_id,
                    last_ns: now_ns,
                    state: hb.state,
                    degraded: false,
                    silent: false,
                });
                change(
                    &self.entries.last().expect("pushed").name(),
                    Change::Appeared,
                );
                self.entries.len() - 1
            }
            None => return,
        };
        let e = &mut self.entries[i];
        let name = e.name();
        if e.silent {
            change(&name, Change::Back);
        }
        if degraded != e.degraded {
            change(
                &name,
                if degraded {
                    Change::Degraded
                } else {
                    Change::Recovered
                },
            );
        }
        if hb.state == HeartbeatState::Stopping as u32 && e.state != hb.state {
            change(&name, Change::Stopping);
        }
        *e = Entry {
            id: e.id,
            last_ns: now_ns,
            state: hb.state,
            degraded,
            silent: false,
        };
    }

    /// Marks processes silent at `now_ns` (not those that said they stop);
    /// calls `change` for each newly silent one.
    pub fn sweep(&mut self, now_ns: u64, mut change: impl FnMut(&str, Change)) {
        for e in &mut self.entries {
            let quiet = now_ns.saturating_sub(e.last_ns) > self.silent_after_ns;
            if quiet && !e.silent && e.state != HeartbeatState::Stopping as u32 {
                e.silent = true;
                change(&e.name(), Change::Silent);
            }
        }
    }

    /// (processes, degraded, silent).
    pub fn counts(&self) -> (usize, usize, usize) {
        (
            self.entries.len(),
            self.entries.iter().filter(|e| e.degraded).count(),
            self.entries.iter().filter(|e| e.silent).count(),
        )
    }

    /// The table for the stats file.
    pub fn to_json(&self, now_ns: u64) -> Value {
        Value::Object(
            self.entries
                .iter()
                .map(|e| {
                    let state = match HeartbeatState::try_from(e.state) {
                        Ok(HeartbeatState::Starting) => "starting",
                        Ok(HeartbeatState::Ready) => "ready",
                        Ok(HeartbeatState::Stopping) => "stopping",
                        Err(_) => "unknown",
                    };
                    (
                        e.name(),
                        json!({
                            "state": state,
                            "degraded": e.degraded,
                            "silent": e.silent,
                            "last_beat_age_ms": now_ns.saturating_sub(e.last_ns) as f64 / 1e6,
                        }),
                    )
                })
                .collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hb(id: &str, state: HeartbeatState, degraded: bool) -> Heartbeat {
        Heartbeat {
            state: state as u32,
            flags: if degraded { HEARTBEAT_FLAG_DEGRADED } else { 0 },
            process_id: sepf_msgs::encode_process_id(id).unwrap(),
            ..Heartbeat::default()
        }
    }

    #[test]
    fn the_ground_hears_what_changed() {
        let mut t = HealthTable::new(1_000);
        let mut seen = Vec::new();
        let mut log = |n: &str, c: Change| seen.push((n.to_string(), c));
        t.beat(&hb("filter", HeartbeatState::Ready, false), 0, &mut log);
        t.beat(&hb("filter", HeartbeatState::Ready, true), 100, &mut log);
        t.beat(&hb("sensor", HeartbeatState::Ready, false), 100, &mut log);
        t.sweep(1_500, &mut log); // filter quiet since 100, sensor too
        t.beat(&hb("filter", HeartbeatState::Ready, false), 1_600, &mut log);
        t.beat(
            &hb("sensor", HeartbeatState::Stopping, false),
            1_700,
            &mut log,
        );
        t.sweep(5_000, &mut log); // filter silent again; sensor said it stops
        assert_eq!(
            seen,
            [
                ("filter".into(), Change::Appeared),
                ("filter".into(), Change::Degraded),
                ("sensor".into(), Change::Appeared),
                ("filter".into(), Change::Silent),
                ("sensor".into(), Change::Silent),
                ("filter".into(), Change::Back),
                ("filter".into(), Change::Recovered),
                ("sensor".into(), Change::Back),
                ("sensor".into(), Change::Stopping),
                ("filter".into(), Change::Silent),
            ]
        );
        assert_eq!(t.counts(), (2, 0, 1));
    }

    #[test]
    fn the_vehicle_forwards_each_process_newest_beat_once() {
        let mut l = Latest::default();
        let mut a = hb("filter", HeartbeatState::Ready, false);
        l.keep(a);
        a.seq = 5;
        l.keep(a);
        l.keep(hb("sensor", HeartbeatState::Ready, false));
        let mut out = Vec::new();
        l.take_new(|b| out.push(b.seq));
        assert_eq!(out, [5, 0]);
        out.clear();
        l.take_new(|b| out.push(b.seq));
        assert!(out.is_empty(), "nothing new, nothing forwarded");
    }
}
