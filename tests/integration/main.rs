//! The service's integration tests in one binary: each module is one concern (the REST and
//! gRPC APIs, the store, the job queue, the importers, TLS, the dashboard), and they share the
//! helpers in `common`, `store_support` and `browser`. One binary links the whole service once
//! instead of once per file, which is most of what a clean CI build spends on tests.
#[macro_use]
mod store_support;
mod browser;
mod common;

mod api_auth;
mod api_conformance;
mod api_dashboard;
mod api_datasets;
mod api_failures;
mod api_jobs;
mod api_maps;
mod api_postgres;
mod api_restart;
mod api_rolling_restart;
mod api_terrain;
mod cli_upload;
mod grpc_actions;
mod grpc_health;
mod grpc_shutdown;
mod import_mcap;
mod import_parquet;
mod jobs_pipeline;
mod jobs_queue;
mod jobs_runner;
mod serve_logs;
mod store_records;
mod store_upload;
mod test_helpers;
mod tls;
mod ui_browser;
mod upload_properties;
