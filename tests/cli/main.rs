//! End-to-end tests of the `gfems` binary (each spawns `env!("CARGO_BIN_EXE_gfems")`),
//! one module per command or concern, in one test binary: libtest then runs them on all
//! its threads (most modules hold one or two long tests, which as binaries of their own
//! ran one after another on one core), and one binary is linked instead of thirteen.
//!
//! Every test is independent of the others running beside it: its own temporary
//! folders (`tempfile`), services on port 0, no change of the process's environment or
//! working directory. Run one module with `cargo test --release --test cli -- serve::`.

mod common;

mod frictions;
mod ieee13_island;
mod limits;
mod other_feeders;
mod output_safety;
mod plan;
mod plan_confirm;
mod powerflow;
mod report;
mod run;
mod run_hardware;
mod run_pinned;
mod serve;
mod simulate;
