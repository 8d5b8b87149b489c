//! gfems scheduler crate: profiles, scenarios, the dispatch problem, limits and
//! closed-loop verification. The EMS sees the plant only through `plant`'s public API.
//!
//! - [`profile`]: CSV time series (chrono), validation, resampling to the dispatch
//!   interval;
//! - [`scenario`]: everything a run needs (TOML, serde), with the reference paper's
//!   defaults;
//! - [`problem`]: the dispatch optimisation (clarabel);
//! - [`day_ahead`]: the day-ahead plan with the plant in the loop;
//! - [`cache`]: figures derived from a plant alone (its PUF limit), kept on disk;
//! - [`limits`]: PUF-VUF curves, power-unbalance limit tables and the sequence model;
//! - [`real_time`]: the receding-horizon re-plan at every dispatch interval;
//! - [`hardware`]: the closed loop's plant as the hardware and its protection run it
//!   (BMS, current limits, UFLS, frequency-watt, blackouts);
//! - [`scheduler`]: the real-time scheduler as a state machine of requests and answers
//!   (what `gfems run` and `gfems serve` drive);
//! - [`verify`]: the closed loop over the day with the plant, and its violations;
//! - [`voltage`]: node voltages linearised in the operator's decisions, for the plan;
//! - [`emt_window`]: EMT windows at the dispatch steps on the BESS EMT model;
//! - [`report`]: plan files (CSV, JSON, SVG);
//! - [`run_report`]: the closed-loop day's files (CSV, JSON, SVG, HTML);
//! - [`svg`]: the charts of the reports.

// Index loops over intervals and phases read like the formulation they implement.
#![allow(clippy::needless_range_loop)]

pub mod cache;
pub mod day_ahead;
pub mod emt_window;
pub mod groups;
pub mod hardware;
pub mod limits;
pub mod problem;
pub mod profile;
pub mod real_time;
pub mod report;
pub mod run_report;
pub mod scenario;
pub mod scheduler;
pub mod svg;
pub mod variation;
pub mod verify;
pub mod voltage;

pub use plant;
