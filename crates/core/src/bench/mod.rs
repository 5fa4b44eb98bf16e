//! Benchmarks of the numerical core at the reference scale (docs/design.md §7); the service's
//! `causalnav bench ...` prints them as JSON.

pub mod estimate;
pub mod plan;

/// Peak resident set size of this process in MiB (`VmHWM` of /proc/self/status), if readable.
pub fn peak_rss_mib() -> Option<f64> {
    status_mib("VmHWM:")
}

/// Resident set size of this process now, in MiB (`VmRSS`), if readable.
pub fn rss_mib() -> Option<f64> {
    status_mib("VmRSS:")
}

fn status_mib(key: &str) -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(key))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Reset the peak RSS to the current RSS (Linux `clear_refs` code 5); `false` if refused.
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}
