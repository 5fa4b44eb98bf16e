//! Simulators and experiments (DESIGN §6).

pub mod mass;
