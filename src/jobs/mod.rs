//! Background jobs (DESIGN §5.4): queue, leases, runner.
