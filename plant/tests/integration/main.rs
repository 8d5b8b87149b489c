//! The plant crate's integration tests, one module per subject, in one test binary:
//! libtest then runs them on all its threads (as binaries of their own cargo ran them
//! one after another on one core), and one binary is linked instead of fourteen.
//! `emt_alloc.rs` stays a binary of its own (see there).
//!
//! Every test is independent of the others running beside it: its own temporary
//! folders, no change of the process's environment or working directory. Run one
//! module with `cargo test --release -p plant --test integration -- emt_bess::`.

mod common;

mod bess_sequence_impedance;
mod dss_reader;
mod emt_basic;
mod emt_bess;
mod emt_breakers;
mod emt_control;
mod emt_phasor;
mod ieee123_reference;
mod opendss_cables;
mod opendss_der;
mod opendss_feeders;
mod phasor_analytic;
mod unbalance_curves;
