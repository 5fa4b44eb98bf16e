//! REST and gRPC front ends over the service core (docs/design.md §5): auth, the wire error and
//! its mappings, request metrics and the OpenAPI document.
//!
//! `rest` (one file per resource) and `grpc` are thin translations onto [`crate::service`];
//! `error` is the wire error with its two mappings and the one conversion from the service's
//! error; `auth` checks bearer tokens on both protocols.

pub mod auth;
pub mod error;
pub mod grpc;
pub mod metrics;
pub mod openapi;
pub mod rest;

pub use error::ApiError;
