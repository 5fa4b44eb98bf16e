//! causalnav-sim: the simulators and the paper's experiments (docs/design.md §6), kept out of
//! the service so that the server binary does not link the physics engine.

pub mod mass;
pub mod offroad;
pub mod race;
pub mod report;
