//! The per-step loop allocates nothing: a counting global allocator watches 2000 steps
//! of the IEEE 123 feeder and of an inverter circuit with a Thevenin source and loads.
//! Only the stepping thread's allocations count: the test harness's own threads (its
//! main thread collecting results) allocate at times of their choosing, which made a
//! process-wide count fail once in a few runs on a busy machine.
//!
//! A test binary of its own, not a module of `tests/integration`: a `#[global_allocator]`
//! is the whole process's, so there every other test would run under the counting
//! allocator, and this count would share the process with their threads.

use num_complex::Complex64;
use plant::emt::build::NetworkOptions;
use plant::emt::elements::{Resistor, TheveninSource, Waveform};
use plant::emt::inverter::{AveragedInverter, InverterParams};
use plant::emt::{Circuit, Simulation};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    /// Set on the thread whose allocations are counted, and that thread's count
    /// (const-initialised: using them allocates nothing).
    static WATCHED: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    if WATCHED.with(Cell::get) {
        ALLOCS.with(|a| a.set(a.get() + 1));
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn steps_allocate(sim: &mut Simulation, mut each: impl FnMut(&mut Simulation)) -> usize {
    sim.step().unwrap();
    let before = ALLOCS.with(Cell::get);
    WATCHED.with(|w| w.set(true));
    for _ in 0..2000 {
        each(sim);
        sim.step().unwrap();
    }
    WATCHED.with(|w| w.set(false));
    ALLOCS.with(Cell::get) - before
}

#[test]
fn stepping_does_not_allocate() {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/ieee123/IEEE123Master.dss");
    let net = plant::dss::read_file(&path).unwrap().network;
    let mut c = Circuit::new();
    c.add_network(&net, &NetworkOptions::default()).unwrap();
    let mut sim = Simulation::new(c, 50e-6).unwrap();
    assert_eq!(steps_allocate(&mut sim, |_| {}), 0, "IEEE 123");

    let mut c = Circuit::new();
    let t = [c.node("inv", 1), c.node("inv", 2), c.node("inv", 3)];
    let inv = AveragedInverter::new("bess", &mut c, t, &InverterParams::default()).unwrap();
    let inv = c.add(inv);
    let g = c.node("grid", 1);
    c.add(
        TheveninSource::new(
            "g",
            &[0],
            &[g],
            vec![Waveform::Sinusoid {
                rms: Complex64::new(277.0, 0.0),
                frequency_hz: 60.0,
            }],
            &[0.1],
            &[1e-4],
        )
        .unwrap(),
    );
    for (k, &n) in t.iter().enumerate() {
        c.add(Resistor::new(&format!("r{k}"), n, g, 0.2).unwrap());
    }
    let mut sim = Simulation::new(c, 50e-6).unwrap();
    let mut k = 0.0f64;
    let n = steps_allocate(&mut sim, |s| {
        k += 1.0;
        s.component_mut::<AveragedInverter>(inv)
            .unwrap()
            .set_command([100.0 * (k * 0.02).cos(), 0.0, -100.0 * (k * 0.02).cos()]);
    });
    assert_eq!(n, 0, "inverter circuit");
}

/// The counter is live: a step that allocates (a boxed value per step) is seen, 2000
/// times.
#[test]
fn the_counter_sees_allocations_on_the_watched_thread() {
    let mut c = Circuit::new();
    let a = c.node("a", 1);
    c.add(Resistor::new("r", a, 0, 1.0).unwrap());
    let mut sim = Simulation::new(c, 50e-6).unwrap();
    let n = steps_allocate(&mut sim, |_| {
        std::hint::black_box(Box::new(1u64));
    });
    assert_eq!(n, 2000);
}
