//! Sequence quantities (being written).
