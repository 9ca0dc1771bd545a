//! A counting global allocator for the zero-allocation tests of the
//! services' loops (feature `testing`): it forwards every call to the
//! system allocator and counts the allocations made on a thread while that
//! thread has counting switched on, so the test's own publishing and other
//! threads do not count: the count is per thread too, so tests counting at
//! the same time on the harness's threads do not see each other's.
//!
//! A test binary installs it and counts one call:
//!
//! ```ignore
//! use sepf_node::alloc_counter::{allocations_in, CountingAllocator};
//!
//! #[global_allocator]
//! static GLOBAL: CountingAllocator = CountingAllocator;
//!
//! assert_installed();
//! let (_, n) = allocations_in(|| loop_body.cycle());
//! assert_eq!(n, 0);
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The allocator to install with `#[global_allocator]`: the system
/// allocator, counting what [`allocations_in`] asks for.
pub struct CountingAllocator;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    /// This thread's allocations while it counted.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

/// Counts one allocation if this thread counts now (nothing while its
/// thread-locals are being torn down).
fn count() {
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: every call is forwarded to the system allocator unchanged; the
// flag and the counter are const-initialised thread-local `Cell`s without
// destructors, which do not allocate.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: the caller's contract for `alloc` is passed on.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: the caller's contract for `realloc` is passed on.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Runs `f` and returns its result with the allocations (and reallocations)
/// it made on this thread. Counts only when [`CountingAllocator`] is the
/// global allocator of the binary; otherwise the count is 0.
pub fn allocations_in<T>(f: impl FnOnce() -> T) -> (T, u64) {
    let before = ALLOCATIONS.with(Cell::get);
    COUNTING.with(|c| c.set(true));
    let out = f();
    COUNTING.with(|c| c.set(false));
    (out, ALLOCATIONS.with(Cell::get) - before)
}

/// Panics unless [`CountingAllocator`] is this binary's global allocator:
/// without it every count is 0, and a zero-allocation test would pass
/// whatever its loop does. Call it before counting.
pub fn assert_installed() {
    let (_, n) = allocations_in(|| std::hint::black_box(Vec::<u8>::with_capacity(8)));
    assert_eq!(n, 1, "the counting allocator is installed");
}
