//! An allocator that counts the calling thread's allocations, for the tests that show a step
//! of the control path allocates nothing after warm-up. A test binary installs it with
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOCATOR: reckon_kit::alloc_count::Counting = reckon_kit::alloc_count::Counting;
//! ```
//!
//! and compares [`allocations`] before and after the steps. Only the calling thread counts, so
//! the test harness's other threads do not disturb it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

/// The system allocator, counting allocations and reallocations per thread.
#[derive(Debug, Clone, Copy, Default)]
pub struct Counting;

#[allow(unsafe_code)]
// SAFETY: every call is forwarded to the system allocator unchanged; counting touches only a
// const-initialised thread-local Cell (it allocates nothing and has no destructor), and
// `try_with` makes a call during thread teardown a no-op.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: the caller's contract, passed on.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, pointer: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(pointer, layout) }
    }

    unsafe fn realloc(&self, pointer: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: as above.
        unsafe { System.realloc(pointer, layout, size) }
    }
}

/// Allocations (and reallocations) this thread made so far, when [`Counting`] is the global
/// allocator; 0 otherwise.
pub fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}
