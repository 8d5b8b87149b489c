//! OpenDSS script reader (being written).
