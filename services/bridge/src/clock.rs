//! The other machine's clock, bounded from below, so a stamp it sends is
//! never taken as younger than it is.
//!
//! Two machines' monotonic clocks share no origin. Each side pings the
//! other: a ping leaves at local `t0`, the other side answers it at its own
//! `tr`, the answer arrives at local `t1`. The other side's `tr` happened
//! somewhere in local `[t0, t1]`, so the offset `θ = local − remote` lies in
//! `[t0 − tr, t1 − tr]`. A remote stamp `s` maps to the local `s + θ_lo`
//! with `θ_lo` the largest lower bound of recent probes: never later than
//! the true local instant, at most one round trip earlier. A command's age
//! is thereby overestimated (by at most the best round trip in the window),
//! never underestimated: a late command is judged late, possibly a little
//! early, never the other way round.
//!
//! Only probes of the last [`ClockMap::window_ns`] count, so drift between
//! the two crystals (tens of ppm) moves the bound by well under a
//! millisecond before the probe falls out; with no probe in the window the
//! map says `None` and the bridge refuses remote stamps.

/// One probe's bounds on `θ` and when it completed (local ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Probe {
    lower: i64,
    round_trip_ns: u64,
    done_ns: u64,
}

/// Recent clock probes (fixed capacity, no allocation after `new`).
#[derive(Debug, Clone)]
pub struct ClockMap {
    probes: Vec<Probe>,
    next: usize,
    window_ns: u64,
}

impl ClockMap {
    /// Probes kept at most.
    pub const CAPACITY: usize = 32;

    /// A map counting probes of the last `window_ns`.
    pub fn new(window_ns: u64) -> Self {
        Self {
            probes: Vec::with_capacity(Self::CAPACITY),
            next: 0,
            window_ns,
        }
    }

    /// The window, ns.
    pub fn window_ns(&self) -> u64 {
        self.window_ns
    }

    /// Adds a probe: sent at local `t0_ns`, answered at remote
    /// `remote_ns`, answer received at local `t1_ns`. A probe with `t1 <
    /// t0` (not one of ours, or corrupted) is ignored: returns `false`.
    pub fn add(&mut self, t0_ns: u64, remote_ns: u64, t1_ns: u64) -> bool {
        if t1_ns < t0_ns {
            return false;
        }
        let probe = Probe {
            lower: t0_ns as i64 - remote_ns as i64,
            round_trip_ns: t1_ns - t0_ns,
            done_ns: t1_ns,
        };
        if self.probes.len() < Self::CAPACITY {
            self.probes.push(probe);
        } else {
            self.probes[self.next] = probe;
        }
        self.next = (self.next + 1) % Self::CAPACITY;
        true
    }

    fn recent(&self, now_ns: u64) -> impl Iterator<Item = &Probe> {
        self.probes
            .iter()
            .filter(move |p| now_ns.saturating_sub(p.done_ns) <= self.window_ns)
    }

    /// The largest lower bound on `local − remote` of the probes in the
    /// window at local `now_ns`, if any.
    pub fn offset_lower_ns(&self, now_ns: u64) -> Option<i64> {
        self.recent(now_ns).map(|p| p.lower).max()
    }

    /// A remote stamp in local time, never later than the instant it
    /// names, nor than `now_ns` (`None`: no probe in the window).
    pub fn to_local(&self, remote_ns: u64, now_ns: u64) -> Option<u64> {
        let lower = self.offset_lower_ns(now_ns)?;
        let local = (remote_ns as i64).saturating_add(lower).max(0) as u64;
        Some(local.min(now_ns))
    }

    /// The newest probe's round trip, ns.
    pub fn last_round_trip_ns(&self) -> Option<u64> {
        // `next` is one past the newest, whether the ring is full or filling.
        let i = (self.next + Self::CAPACITY - 1) % Self::CAPACITY;
        self.probes.get(i).map(|p| p.round_trip_ns)
    }

    /// The newest probe's completion, local ns.
    pub fn last_probe_ns(&self) -> Option<u64> {
        self.probes.iter().map(|p| p.done_ns).max()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn no_probe_no_mapping() {
        let m = ClockMap::new(10_000_000_000);
        assert_eq!(m.to_local(5, 10), None);
    }

    #[test]
    fn probes_out_of_the_window_stop_counting() {
        let mut m = ClockMap::new(1_000);
        assert!(m.add(100, 50, 110));
        assert_eq!(m.offset_lower_ns(500), Some(50));
        assert_eq!(m.offset_lower_ns(2_000), None);
        assert!(!m.add(100, 50, 90), "an answer before its ping is refused");
    }

    #[test]
    fn the_tightest_bound_wins_and_capacity_is_fixed() {
        let mut m = ClockMap::new(u64::MAX);
        // True offset 1_000: remote = local - 1_000.
        for k in 0..100u64 {
            let t0 = 10_000 + k * 100;
            let rt = 10 + (k % 7) * 20; // round trips 10..130 ns
            let tr = t0 + rt / 2 - 1_000;
            m.add(t0, tr, t0 + rt);
        }
        assert_eq!(m.probes.len(), ClockMap::CAPACITY);
        let lower = m.offset_lower_ns(20_000).unwrap();
        assert!((1_000 - 5..=1_000).contains(&lower), "{lower}");
    }

    proptest! {
        /// Whatever the offset, the delays and their asymmetry, a mapped
        /// stamp is never later than the true local instant, and earlier
        /// by at most the best round trip in the window.
        #[test]
        fn a_mapped_stamp_is_never_younger_than_it_is(
            offset in -1_000_000_000_000i64..1_000_000_000_000,
            delays in proptest::collection::vec((0u64..50_000_000, 0u64..50_000_000), 1..20),
            stamp_back in 0u64..1_000_000_000,
        ) {
            let base: u64 = 2_000_000_000_000;
            let mut m = ClockMap::new(u64::MAX);
            let mut t = base;
            let mut best_rt = u64::MAX;
            for (out, back) in &delays {
                let t0 = t;
                let at_remote_local = t0 + out;
                let tr = (at_remote_local as i64 - offset) as u64;
                let t1 = at_remote_local + back;
                m.add(t0, tr, t1);
                best_rt = best_rt.min(out + back);
                t = t1 + 1_000_000;
            }
            // A remote stamp of an instant `stamp_back` before now.
            let now = t;
            let true_local = now - stamp_back;
            let remote = (true_local as i64 - offset) as u64;
            let mapped = m.to_local(remote, now).unwrap();
            prop_assert!(mapped <= true_local);
            prop_assert!(true_local - mapped <= best_rt);
        }
    }
}
