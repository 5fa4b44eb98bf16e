//! Simulators and experiments (DESIGN §6).

pub mod mass;
pub mod race;
pub mod report;
