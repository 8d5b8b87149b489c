//! The ems crate's integration tests, one module per subject, in one test binary:
//! libtest then runs them on all its threads (as binaries of their own, each with a
//! test or a few, cargo ran them one after another on one core), and one binary is
//! linked instead of fifteen.
//!
//! Every test is independent of the others running beside it: its own temporary
//! folders (`tempfile`), no change of the process's environment or working directory.
//! Run one module with
//! `cargo test --release -p ems --test integration -- verify_closed_loop::`.

mod day_ahead_plant;
mod emt_window;
mod hardware_fuzz;
mod hardware_known;
mod limits_safety;
mod problem_groups;
mod problem_ieee123_day;
mod problem_known;
mod problem_peer_lp;
mod profile_read;
mod reserve_known;
mod verify_closed_loop;
mod verify_resolver;
mod verify_soc_value;
mod voltage_linear;
