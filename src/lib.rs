//! causalnav: de-biased motion-model learning and diffusion-MDP planning as a service.
//!
//! The numerical core (`estimate`, `plan`) knows nothing of HTTP or SQL; `store`, `jobs` and
//! `api` are the service layers that call it. `sim` holds the simulators and experiments.

// Numerical kernels index several arrays in lockstep; iterator chains there read worse.
#![allow(clippy::needless_range_loop)]
// `!(x > 0.0)` is how validation rejects NaN together with the out-of-range values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Constants keep the digits of their reference (e.g. the Cody–Waite split of ln 2).
#![allow(clippy::excessive_precision)]

pub mod api;
pub mod bench;
pub mod estimate;
pub mod jobs;
pub mod pipeline;
pub mod plan;
pub mod sim;
pub mod store;

/// Generated gRPC code for `proto/causalnav.proto` (docs/design.md §5.2).
pub mod proto {
    #![allow(missing_docs, clippy::all)]
    tonic::include_proto!("causalnav.v1");

    /// The encoded file descriptor set, for gRPC server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/causalnav_descriptor.bin"));
}
