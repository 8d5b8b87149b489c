//! gfems scheduler crate: profiles, scenarios, the dispatch problem, limits and
//! closed-loop verification. The EMS sees the plant only through `plant`'s public API.
//!
//! - [`profile`]: CSV time series (chrono), validation, resampling to the dispatch
//!   interval;
//! - [`scenario`]: everything a run needs (TOML, serde), with the reference paper's
//!   defaults;
//! - [`problem`]: the dispatch optimisation (clarabel).

pub mod groups;
pub mod problem;
pub mod profile;
pub mod scenario;

pub use plant;
