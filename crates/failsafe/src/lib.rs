//! sepf-failsafe: the fail-safe rules of the stack as plain functions and
//! types, without IPC, so the services and the lockstep simulator run the
//! same code:
//!
//! - [`filter`]: what the filter's newest inputs mean at an instant (fresh,
//!   stale, invalid → a status; every status but `Ok` and `NoCommand`
//!   brakes), the reference one step produces, and when one is due.
//! - [`sensors`]: several sensors in front of one filter (the union of
//!   their newest fresh clouds, per-sensor staleness and counters, the
//!   field-of-view policy, the body box), with [`coverage`] (what a sensor
//!   sees) and [`stray`] (the stray-return debounce).
//! - [`vehicle`]: how the vehicle holds a reference (zero-order hold while
//!   fresh, brake before the first and once it is stale).
//!
//! Both work on the contract's payload types (`sepf-msgs` without its
//! iceoryx2 feature) and on monotonic nanoseconds passed in, never a clock
//! of their own: the services pass `CLOCK_MONOTONIC`, the simulator its
//! simulated clock.
//!
//! ```
//! use std::time::Duration;
//! use sepf_failsafe::filter::{FailSafeFilter, Timeouts};
//! use sepf_msgs::ReferenceStatus;
//!
//! let filter = sepf::Filter::new(sepf::Params::default()).unwrap();
//! let guard = FailSafeFilter::new(filter, Timeouts::default(), 100_000);
//! // No cloud yet: the reference brakes.
//! let computed = guard.compute(1_000_000_000, None);
//! assert_eq!(computed.assessment.status, ReferenceStatus::NoCloud);
//! assert_eq!(computed.reference.v_ref, [0.0; 3]);
//! ```

pub mod coverage;
pub mod filter;
pub mod sensors;
pub mod stray;
pub mod vehicle;
