//! `eventually`: poll a condition until it holds or a timeout passes, then fail naming what was
//! awaited and what the last poll saw. `common` re-exports it; the store-level tests that do not
//! use `common` include this file alone (`#[path = "common/eventually.rs"] mod eventually;`).
// Each test crate uses a part of this module.
#![allow(dead_code)]

use std::fmt::Display;
use std::future::Future;
use std::ops::ControlFlow;
use std::time::Duration;

/// How often [`eventually`] polls.
pub const POLL_EVERY: Duration = Duration::from_millis(20);

/// What one poll found: ready with a value, or not yet (with what it saw, for the failure
/// message).
pub trait Polled {
    /// What [`eventually`] returns once the condition holds.
    type Ready;
    /// `Ok` when ready; `Err` with a description of the last observation, if there is one.
    fn ready(self) -> Result<Self::Ready, Option<String>>;
}

impl Polled for bool {
    type Ready = ();
    fn ready(self) -> Result<(), Option<String>> {
        if self {
            Ok(())
        } else {
            Err(None)
        }
    }
}

impl<T> Polled for Option<T> {
    type Ready = T;
    fn ready(self) -> Result<T, Option<String>> {
        self.ok_or(None)
    }
}

/// `Break(value)` is ready; `Continue(seen)` is not yet, and `seen` is named if time runs out.
impl<B, C: Display> Polled for ControlFlow<B, C> {
    type Ready = B;
    fn ready(self) -> Result<B, Option<String>> {
        match self {
            ControlFlow::Break(b) => Ok(b),
            ControlFlow::Continue(c) => Err(Some(c.to_string())),
        }
    }
}

/// Poll `check` every [`POLL_EVERY`] until it is ready (`true`, `Some`, `Break`) and return
/// its value; panic naming `what` and the last observation once `timeout` has passed. A poll
/// still running at the deadline fails too, so a hung request cannot outlast the timeout.
/// Assertions inside `check` fail at once (a state the awaited one can never follow).
pub async fn eventually<F, Fut, P>(what: impl Display, timeout: Duration, check: F) -> P::Ready
where
    F: FnMut() -> Fut,
    Fut: Future<Output = P>,
    P: Polled,
{
    eventually_every(what, timeout, POLL_EVERY, check).await
}

/// [`eventually`], polling every `every` (where what a test observes depends on the rate).
pub async fn eventually_every<F, Fut, P>(
    what: impl Display,
    timeout: Duration,
    every: Duration,
    mut check: F,
) -> P::Ready
where
    F: FnMut() -> Fut,
    Fut: Future<Output = P>,
    P: Polled,
{
    let deadline = tokio::time::Instant::now() + timeout;
    let mut polls = 0u64;
    let mut last = None;
    loop {
        polls += 1;
        match tokio::time::timeout_at(deadline, check()).await {
            Ok(polled) => match polled.ready() {
                Ok(ready) => return ready,
                Err(seen) => last = seen.or(last),
            },
            Err(_) => panic!(
                "timed out after {timeout:?} waiting for {what}: poll {polls} was still running \
                 at the deadline{}",
                seen(&last)
            ),
        }
        // No time left for another poll after the pause: give up now rather than start a poll
        // the deadline would cut short.
        if tokio::time::Instant::now() + every >= deadline {
            panic!(
                "timed out after {timeout:?} waiting for {what} ({polls} polls){}",
                seen(&last)
            );
        }
        tokio::time::sleep(every).await;
    }
}

fn seen(last: &Option<String>) -> String {
    match last {
        Some(s) => format!("; last seen: {s}"),
        None => String::new(),
    }
}
