//! Stepping and resetting a native MinAtar game allocates nothing once it has warmed up, also under the
//! time limit of `max_steps`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use fame_envs::{make, ActionRef, ObsRef, MINATAR_IDS};

struct CountingAllocator;

thread_local! {
    /// Allocations made by this thread (tests run in parallel threads; each counts its own).
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

fn count() {
    // try_with: the thread-local may already be gone while a thread shuts down.
    let _ = ALLOCATIONS.try_with(|a| a.set(a.get() + 1));
}

// SAFETY: forwards to the system allocator, only counting calls.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn stepping_allocates_nothing() {
    let limited = MINATAR_IDS.map(|id| format!("{id}?max_steps=300"));
    for id in MINATAR_IDS
        .iter()
        .copied()
        .chain(limited.iter().map(String::as_str))
    {
        let mut env = make(id).unwrap();
        let mut state = 0x9E37_79B9_7F4A_7C15_u64;
        let mut play = |env: &mut Box<dyn fame_envs::Env>, steps: usize| {
            let mut lit = 0usize;
            for _ in 0..steps {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let step = env.step(ActionRef::Discrete((state % 6) as i64)).unwrap();
                if step.terminated || step.truncated {
                    env.reset(None).unwrap();
                }
                let ObsRef::U8(obs) = env.observation() else {
                    unreachable!()
                };
                lit += obs.iter().map(|&b| usize::from(b)).sum::<usize>();
            }
            lit
        };
        play(&mut env, 10_000);
        let before = allocations();
        let lit = play(&mut env, 200_000);
        let allocations = allocations() - before;
        assert!(lit > 0);
        assert_eq!(
            allocations, 0,
            "{id}: {allocations} allocations in 200,000 steps"
        );
    }
}

/// A bridged step allocates nothing on the Rust side (Python's own allocations are not Rust's and are
/// not counted here).
#[cfg(feature = "embed")]
#[test]
fn bridged_steps_allocate_nothing_in_rust() {
    for (id, steps) in [
        ("gym/CartPole-v1", 5_000),
        ("metaworld/reach", 300),
        ("ale/Freeway", 300),
    ] {
        let mut env = make(id).unwrap_or_else(|e| panic!("{e}"));
        let action = [0.5f32, -0.5, 0.25, 0.0];
        let play = |env: &mut Box<dyn fame_envs::Env>, steps: usize| {
            for t in 0..steps {
                let a = match env.action_space() {
                    fame_envs::Space::Discrete { n } => ActionRef::Discrete((t as u64 % n) as i64),
                    _ => ActionRef::Continuous(&action),
                };
                let step = env.step(a).unwrap();
                if step.terminated || step.truncated {
                    env.reset(None).unwrap();
                }
            }
        };
        play(&mut env, 50);
        let before = allocations();
        play(&mut env, steps);
        let allocations = allocations() - before;
        assert_eq!(
            allocations, 0,
            "{id}: {allocations} Rust allocations in {steps} steps"
        );
    }
}
