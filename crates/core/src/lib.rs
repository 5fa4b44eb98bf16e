//! causalnav-core: the numerical core — de-biased moment estimation (`estimate`), diffusion-MDP
//! planning (`plan`) and the path from one to the other (`pipeline`), with their benchmarks.
//!
//! It knows nothing of HTTP, SQL or async runtimes: its dependency tree holds no tokio, sqlx,
//! axum or tonic (docs/design.md §1).

pub mod angle;
pub mod bench;
pub mod cancel;
pub mod estimate;
pub mod json_int;
#[cfg(feature = "openapi")]
pub mod openapi;
pub mod pipeline;
pub mod plan;
pub mod points;
pub mod terrain;

pub use cancel::CancelFlag;
pub use points::{PointError, QueryPoint, QueryPoints, MAX_QUERY_MAGNITUDE};
