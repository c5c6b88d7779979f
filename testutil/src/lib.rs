//! Test helpers shared by the workspace's test binaries.
//!
//! [`CountingAllocator`] counts the heap allocations (and reallocations) of
//! the calling thread only, so the test harness's own threads do not disturb
//! a count. A test binary installs it with
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: wrenchpilot_testutil::CountingAllocator = wrenchpilot_testutil::CountingAllocator;
//! ```
//! and compares [`allocations`] before and after the code under test.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

/// Allocations (including reallocations) made so far by this thread.
pub fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

/// The largest single allocation (or reallocation) this thread asked for
/// since the last [`reset_largest_allocation`], bytes.
pub fn largest_allocation() -> usize {
    LARGEST.with(Cell::get)
}

/// Starts [`largest_allocation`] over.
pub fn reset_largest_allocation() {
    LARGEST.with(|c| c.set(0));
}

/// The system allocator, counting per thread.
pub struct CountingAllocator;

fn count(size: usize) {
    // `try_with`: the thread-local may already be gone while a thread exits.
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    let _ = LARGEST.try_with(|c| c.set(c.get().max(size)));
}

// SAFETY: every call is forwarded unchanged to the system allocator.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}
