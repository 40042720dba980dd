//! What bounds the work of one validation: the configurations it may sweep ([`MAX_CONFIGURATIONS`],
//! counted before the sweep by [`super::Validator::configurations`]) and a [`Stop`] — a deadline and
//! a cancellation flag that the sweep looks at every [`CHECK_EVERY`] configurations.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Most configurations one validation sweeps by default (about a second of work on one core): far
/// more than a real trajectory needs (10 000 points at 1 kHz moving 2 rad/s, checked every 1e-3 rad,
/// is about 30 000), far less than a hostile zig-zag asks for.
pub const MAX_CONFIGURATIONS: usize = 500_000;

/// The sweep looks at its [`Stop`] every this many configurations (a few hundred microseconds).
pub const CHECK_EVERY: usize = 128;

/// When a validation must stop: a deadline, a cancellation flag, or both. Cloning shares the flag.
#[derive(Debug, Clone, Default)]
pub struct Stop {
    deadline: Option<Instant>,
    cancelled: Arc<AtomicBool>,
}

/// Why a validation stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    Deadline,
    Cancelled,
}

impl Stop {
    /// Stop at `deadline` (none: only when cancelled).
    pub fn new(deadline: Option<Instant>) -> Self {
        Stop {
            deadline,
            cancelled: Arc::default(),
        }
    }

    /// Ask every holder of this stop (or a clone) to stop.
    pub fn cancel(&self) {
        self.cancelled.store(true, Ordering::Relaxed);
    }

    /// A guard that cancels when dropped: hold it in the future that waits for the validation, so that
    /// a caller who leaves (the future dropped) stops the work.
    pub fn cancel_on_drop(&self) -> CancelOnDrop {
        CancelOnDrop(self.clone())
    }

    /// Whether to stop now, and why.
    pub fn reason(&self) -> Option<StopReason> {
        if self.cancelled.load(Ordering::Relaxed) {
            Some(StopReason::Cancelled)
        } else if self.deadline.is_some_and(|d| Instant::now() >= d) {
            Some(StopReason::Deadline)
        } else {
            None
        }
    }
}

/// Cancels its [`Stop`] when dropped ([`Stop::cancel_on_drop`]).
#[derive(Debug)]
pub struct CancelOnDrop(Stop);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

/// Why a bounded validation ([`super::Validator::validate_within`]) gave no report.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ValidateError {
    /// Refused before the sweep.
    #[error(
        "would check {count} configurations (waypoints and interpolated configurations at the interpolation resolution); at most {max} are checked in one call"
    )]
    TooManyConfigurations { count: usize, max: usize },
    /// Stopped inside the sweep.
    #[error("stopped ({reason:?}) after {checked} of {count} configurations")]
    Stopped {
        reason: StopReason,
        checked: usize,
        count: usize,
    },
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_stop_reports_cancellation_and_the_deadline() {
        let s = Stop::new(None);
        assert_eq!(s.reason(), None);
        let guard = s.clone().cancel_on_drop();
        assert_eq!(s.reason(), None);
        drop(guard);
        assert_eq!(s.reason(), Some(StopReason::Cancelled));
        let s = Stop::new(Some(Instant::now() + Duration::from_millis(20)));
        assert_eq!(s.reason(), None);
        std::thread::sleep(Duration::from_millis(30));
        assert_eq!(s.reason(), Some(StopReason::Deadline));
    }
}
