//! Simulators and experiments (docs/design.md §6).

pub mod mass;
pub mod race;
pub mod report;
