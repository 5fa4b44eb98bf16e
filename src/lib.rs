//! causalnav: de-biased motion-model learning and diffusion-MDP planning as a service.
//!
//! The numerical core lives in the `causalnav-core` crate (estimate, plan, pipeline) and knows
//! nothing of HTTP or SQL; this crate holds the service layers that call it (docs/design.md §1).
//! The simulators and experiments are the `causalnav-sim` crate.

pub(crate) mod api;
pub mod bench;
pub mod cli;
pub(crate) mod defaults;
pub mod ingest;
pub mod jobs;
pub mod serve;
pub mod service;
pub mod store;
pub mod tls;

/// Generated gRPC code for `proto/causalnav.proto` (docs/design.md §5.2).
pub mod proto {
    #![allow(missing_docs, clippy::all)]
    tonic::include_proto!("causalnav.v1");

    /// The encoded file descriptor set, for gRPC server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/causalnav_descriptor.bin"));
}
