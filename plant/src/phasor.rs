//! Phasor power flow.
