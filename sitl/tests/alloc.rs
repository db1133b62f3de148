//! Stepping a vectorised environment allocates nothing (outside episode resets).
//!
//! A counting global allocator wraps the system one; this file holds a single test so no
//! other test thread allocates while it measures.

#![allow(unsafe_code, clippy::unwrap_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use swarmpilot_sitl::env::SceneSource;
use swarmpilot_sitl::scene::SceneKind;
use swarmpilot_sitl::task::TaskConfig;
use swarmpilot_sitl::vec_env::VecEnv;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards every call unchanged to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as our caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as our caller's.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as our caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steps_do_not_allocate() {
    let sources = SceneKind::PAPER
        .iter()
        .map(|&k| SceneSource::generated(k, 0.5))
        .collect();
    let task = TaskConfig {
        max_steps: 1000,
        ..TaskConfig::default()
    };
    let mut v = VecEnv::new(task, 8, sources, 2, false).unwrap();
    // Gentle sideways drift: nobody reaches a goal, so no episode ends in the window.
    let actions: Vec<f32> = (0..3 * 8 * 3)
        .map(|i| if i % 3 == 1 { 0.3 } else { 0.0 })
        .collect();
    for _ in 0..5 {
        v.step(&actions).unwrap();
    }
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for _ in 0..200 {
        v.step(&actions).unwrap();
    }
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    assert!(
        v.env_done.iter().all(|&d| d == 0),
        "no episode ended in the window"
    );
    assert_eq!(
        after - before,
        0,
        "allocations during 200 steps of 3 envs x 8 drones"
    );
}
