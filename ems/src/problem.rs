//! Dispatch problem (being written).
