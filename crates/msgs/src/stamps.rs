//! Input age from the stamps every payload carries: the one freshness rule
//! every consumer of the contract applies (the filter's and the dynamics'
//! fail-safe rules, the supervisor's monitor).

use core::time::Duration;

/// Nanoseconds from `stamp_ns` to `now_ns` (both `CLOCK_MONOTONIC`); 0 when
/// the stamp is in the future (clock read order between processes).
pub const fn age_ns(now_ns: u64, stamp_ns: u64) -> u64 {
    now_ns.saturating_sub(stamp_ns)
}

/// Whether data stamped `stamp_ns` is older than `timeout` at `now_ns`.
/// A stamp of 0 means "never received" and is always stale.
pub fn is_stale(now_ns: u64, stamp_ns: u64, timeout: Duration) -> bool {
    stamp_ns == 0 || u128::from(age_ns(now_ns, stamp_ns)) > timeout.as_nanos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn staleness_by_stamp() {
        let t = Duration::from_millis(500);
        assert!(!is_stale(1_000_000_000, 600_000_000, t));
        assert!(is_stale(1_000_000_001, 500_000_000, t));
        assert!(
            !is_stale(1_000_000_000, 500_000_000, t),
            "exactly the timeout is fresh"
        );
        assert!(is_stale(1_000_000_000, 0, t), "never received");
        assert_eq!(age_ns(10, 20), 0, "a stamp ahead of now has age 0");
        assert!(!is_stale(10, 20, t));
    }
}
