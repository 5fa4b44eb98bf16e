//! The field-test experiment in simulation (the paper's Table II, docs/design.md §6 `offroad`):
//! a procedurally generated heightfield with steep rocky mounds on the direct routes, a rapier3d
//! ground vehicle whose pitch and progress depend on the slope, a biased operator's logs, the six
//! model-based methods planned on the map's slope feature, and closed-loop trials per leg.

pub mod env;
pub mod experiment;
pub mod operator;
pub mod planning;
pub mod report;
pub mod terrain;
pub mod vehicle;
