//! EMT simulation (being written).
