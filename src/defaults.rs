//! The default of every `serve` setting, stated once: the flags (`serve::ServeConfig`),
//! `ServeConfig::ephemeral` and `service::Limits::default` all read them. A leaf module, so that
//! any layer may use it.

/// `--database-url`: an SQLite file in the working directory.
pub const DATABASE_URL: &str = "sqlite:causalnav.db";
/// `--rest-addr`.
pub const REST_ADDR: &str = "0.0.0.0:8080";
/// `--grpc-addr`.
pub const GRPC_ADDR: &str = "0.0.0.0:50051";
/// `--log`.
pub const LOG: &str = "info";
/// `--max-upload-bytes`: 1 GiB.
pub const MAX_UPLOAD_BYTES: u64 = 1 << 30;
/// `--max-moment-points`.
pub const MAX_MOMENT_POINTS: usize = 4096;
/// `--max-batch`.
pub const MAX_BATCH: usize = 4096;
/// `--max-support-states`: 65 536 plans in about 9 s at 1.3 GiB on the reference machine
/// (README benchmarks); the core's own bound is 2^20.
pub const MAX_SUPPORT_STATES: usize = 65_536;
/// `--workers`.
pub const WORKERS: usize = 1;
/// `--lease-seconds`.
pub const LEASE_SECONDS: f64 = 30.0;
/// `--policy-refresh-ms`.
pub const POLICY_REFRESH_MS: u64 = 1000;
/// `--shutdown-grace-seconds`.
pub const SHUTDOWN_GRACE_SECONDS: f64 = 30.0;
