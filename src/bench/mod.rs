//! `causalnav bench ...`: machine-readable benchmarks at the reference scale (DESIGN §7).

pub mod plan;
