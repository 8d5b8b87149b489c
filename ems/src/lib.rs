//! gfems scheduler crate: profiles, scenarios, the dispatch problem, limits and
//! closed-loop verification. The EMS sees the plant only through `plant`'s public API.
//!
//! - [`profile`]: CSV time series (chrono), validation, resampling to the dispatch
//!   interval;
//! - [`scenario`]: everything a run needs (TOML, serde), with the reference paper's
//!   defaults;
//! - [`problem`]: the dispatch optimisation (clarabel);
//! - [`limits`]: PUF-VUF curves, power-unbalance limit tables and the sequence model;
//! - [`svg`]: the charts of the reports.

// Index loops over intervals and phases read like the formulation they implement.
#![allow(clippy::needless_range_loop)]

pub mod groups;
pub mod limits;
pub mod problem;
pub mod profile;
pub mod scenario;
pub mod svg;

pub use plant;
