//! Cancellation of long numerical work: one flag that the estimator and policy iteration poll
//! between units of work. The service raises it for a user's cancel or a shutdown
//! (docs/design.md §5.4); the core never blocks on it, so it needs no async runtime.
use std::sync::atomic::{AtomicBool, Ordering};

/// A one-way flag: once cancelled it stays cancelled.
#[derive(Debug, Default)]
pub struct CancelFlag(AtomicBool);

/// The flag of work that nobody cancels.
static NEVER: CancelFlag = CancelFlag::new();

impl CancelFlag {
    /// A flag that is not raised.
    pub const fn new() -> Self {
        Self(AtomicBool::new(false))
    }

    /// A shared flag that is never raised, for callers that do not cancel.
    pub fn never() -> &'static CancelFlag {
        &NEVER
    }

    /// Raise the flag; work that polls it stops at its next check.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether the flag was raised. Relaxed: the work only needs to see it eventually, and
    /// stopping publishes nothing that the reader must observe in order.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cancelling_is_one_way_and_never_is_never_raised() {
        let flag = CancelFlag::new();
        assert!(!flag.is_cancelled());
        flag.cancel();
        flag.cancel();
        assert!(flag.is_cancelled());
        assert!(!CancelFlag::never().is_cancelled());
    }
}
