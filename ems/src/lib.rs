//! gfems scheduler crate: profiles, scenarios, the dispatch problem and closed-loop
//! verification. It is a skeleton for now; the plant crate carries the physics.
//!
//! The EMS sees the plant only through `plant`'s public API.

pub use plant;
