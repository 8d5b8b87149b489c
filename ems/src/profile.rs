//! Load and PV profiles (being written).
