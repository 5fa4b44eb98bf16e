//! Where the machine's CPU time went during a load test, read from `/proc` (Linux), so that a
//! report says when the load generator, or the hypervisor, had the cores (docs/design.md §7).
//! On a virtual machine a latency tail measured while half the time was stolen is a fact about
//! the host, not the service.
use serde::Serialize;

/// Cumulative CPU ticks of the whole machine and of this process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CpuTicks {
    /// User, nice, system, irq and softirq time of all cores.
    busy: u64,
    /// Idle and iowait time of all cores.
    idle: u64,
    /// Time the hypervisor ran something else while a core was runnable.
    steal: u64,
    /// User and system time of this process (the load generator).
    process: u64,
}

/// Shares of all cores' time over an interval; `busy + steal + idle` is 1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CpuShares {
    /// Cores running anything (the server, this client and the rest of the machine).
    pub busy: f64,
    /// Stolen by the hypervisor.
    pub steal: f64,
    /// Idle.
    pub idle: f64,
    /// The part of `busy` that was this process.
    pub client: f64,
}

impl CpuTicks {
    /// The counters now, or `None` where `/proc` is not Linux's.
    pub fn read() -> Option<Self> {
        let machine = std::fs::read_to_string("/proc/stat").ok()?;
        let process = std::fs::read_to_string("/proc/self/stat").ok()?;
        Self::parse(&machine, &process)
    }

    /// Parse `/proc/stat` and `/proc/self/stat` text.
    pub fn parse(machine: &str, process: &str) -> Option<Self> {
        let line = machine.lines().find(|l| l.starts_with("cpu "))?;
        let f: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .map(str::parse)
            .collect::<Result<_, _>>()
            .ok()?;
        // user nice system idle iowait irq softirq steal [guest guest_nice]; guest time is
        // already counted in user.
        let at = |i: usize| f.get(i).copied().unwrap_or(0);
        if f.len() < 4 {
            return None;
        }
        // The command name in field 2 may hold spaces and parentheses: count from the last ')'.
        let rest = &process[process.rfind(')')? + 1..];
        let p: Vec<&str> = rest.split_whitespace().collect();
        // After the name: state is field 3, utime field 14 and stime field 15 (proc(5)).
        let utime: u64 = p.get(11)?.parse().ok()?;
        let stime: u64 = p.get(12)?.parse().ok()?;
        Some(Self {
            busy: at(0) + at(1) + at(2) + at(5) + at(6),
            idle: at(3) + at(4),
            steal: at(7),
            process: utime + stime,
        })
    }

    /// The shares from `self` to `later`, or `None` when no tick passed.
    pub fn shares_until(&self, later: &Self) -> Option<CpuShares> {
        let busy = later.busy.checked_sub(self.busy)?;
        let idle = later.idle.checked_sub(self.idle)?;
        let steal = later.steal.checked_sub(self.steal)?;
        let process = later.process.checked_sub(self.process)?;
        let total = (busy + idle + steal) as f64;
        (total > 0.0).then(|| CpuShares {
            busy: busy as f64 / total,
            steal: steal as f64 / total,
            idle: idle as f64 / total,
            client: process as f64 / total,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SELF_AT: &str =
        "4242 (load (gen) x) S 1 4242 4242 0 -1 4194560 100 0 0 0 70 30 0 0 20 0 3 0 100 0 0";

    #[test]
    fn shares_come_from_the_tick_differences() {
        let before = CpuTicks::parse(
            "cpu  100 0 50 1000 10 0 0 40 0 0\ncpu0 50 0 25 500 5 0 0 20 0 0\n",
            SELF_AT,
        )
        .unwrap();
        assert_eq!(
            before,
            CpuTicks {
                busy: 150,
                idle: 1010,
                steal: 40,
                process: 100
            }
        );
        // 400 ticks: 200 busy (60 of them this process), 120 stolen, 80 idle.
        let after = CpuTicks::parse(
            "cpu  250 10 90 1070 20 0 0 160 5 0\n",
            "4242 (load (gen) x) S 1 4242 4242 0 -1 4194560 100 0 0 0 110 50 0 0 20 0 3 0 100 0 0",
        )
        .unwrap();
        let s = before.shares_until(&after).unwrap();
        assert_eq!(
            s,
            CpuShares {
                busy: 0.5,
                steal: 0.3,
                idle: 0.2,
                client: 0.15
            }
        );
        assert_eq!(before.shares_until(&before), None);
        assert_eq!(after.shares_until(&before), None, "counters never run back");
    }

    #[test]
    fn text_that_is_not_proc_is_refused() {
        assert_eq!(CpuTicks::parse("intr 1 2 3\n", SELF_AT), None);
        assert_eq!(CpuTicks::parse("cpu  1 2 x 4\n", SELF_AT), None);
        assert_eq!(CpuTicks::parse("cpu  1 2 3 4\n", "4242 no-paren S 1"), None);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn this_machine_reports_its_counters() {
        let t = CpuTicks::read().expect("/proc/stat and /proc/self/stat on Linux");
        // Burn a little CPU so that at least one tick passes.
        let start = std::time::Instant::now();
        let mut x = 0u64;
        while start.elapsed() < std::time::Duration::from_millis(60) {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
        }
        std::hint::black_box(x);
        let later = CpuTicks::read().unwrap();
        let s = t
            .shares_until(&later)
            .expect("ticks passed in 60 ms of work");
        assert!((s.busy + s.steal + s.idle - 1.0).abs() < 1e-12, "{s:?}");
        assert!(s.client > 0.0 && s.client <= 1.0, "{s:?}");
    }
}
