//! Simulators and experiments (DESIGN §6).

pub mod race;
pub mod report;
