//! The `causalnav` command line.
fn main() {}
