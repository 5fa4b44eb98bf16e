//! REST and gRPC front ends over one core (docs/design.md §5), auth and error mapping.
//!
//! `core` holds the state and the logic; `rest` and `grpc` are thin translations onto it;
//! `error` is the one domain error with its two mappings; `auth` checks bearer tokens on both
//! protocols; `serve` wires the listeners; `client` is the `query` / `loadtest` side.

pub mod auth;
pub mod client;
pub mod core;
pub mod error;
pub mod grpc;
pub mod metrics;
pub mod moments;
pub mod openapi;
pub mod policy;
pub mod rest;
pub mod serve;
pub mod upload;

pub use self::core::{AppCore, Limits};
pub use error::ApiError;
pub use policy::{ActionOutcome, PolicyRef, ServedPolicy};
pub use serve::{RunningServer, ServeConfig};
