//! What bounds the work of one validation: the configurations it may sweep ([`MAX_CONFIGURATIONS`],
//! counted before the sweep by [`super::Validator::configurations`]), the controller samples of its
//! 1 kHz checks ([`MAX_CONTROL_SAMPLES`], counted before any check) and a [`Stop`] — a deadline, a
//! cancellation flag and a work budget (CPU time of the validating thread, [`WORK_BUDGET`]) that the
//! sweep looks at every [`CHECK_EVERY`] configurations.
//!
//! Why a work budget and not only a count: a configuration costs 4 µs when the arm stays
//! clear of itself and up to 40 times more when it folds into itself (the bounding spheres stop
//! pruning and the real-surface bound is computed); a full-range zig-zag of 498 885 configurations
//! took 74 s under the count alone. The budget is what a call may cost, whatever its configurations.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Most configurations one validation sweeps by default: far more than a real trajectory needs
/// (10 000 points at 1 kHz moving 2 rad/s, checked every 1e-3 rad, is about 30 000), far less than a
/// hostile zig-zag asks for. Their cost is bounded by [`WORK_BUDGET`].
pub const MAX_CONFIGURATIONS: usize = 500_000;

/// Most CPU time one bounded validation ([`super::Validator::validate_within`] with a [`Stop`] that
/// has a budget) may spend on its sweeps, by default: a call that needs more is stopped (the
/// service refuses it naming `trajectory.points`). Looked at every [`CHECK_EVERY`] configurations
/// (with a budget: every [`METER_EVERY`]), so a call costs at most this and one check interval.
pub const WORK_BUDGET: Duration = Duration::from_secs(1);

/// Most controller samples (1 kHz, the trajectory's duration × 1000) one bounded validation's
/// `interpolated_accelerations` / `jerks` checks may take: an hour of motion (about 0.3 s of work).
pub const MAX_CONTROL_SAMPLES: usize = 3_600_000;

/// The sweep looks at its [`Stop`] every this many configurations (a few hundred microseconds).
pub const CHECK_EVERY: usize = 128;

/// With a work budget, the sweep reads its thread's CPU clock (a system call, under a microsecond)
/// and looks at its [`Stop`] every this many configurations: a folded configuration can cost over a
/// millisecond, so that [`CHECK_EVERY`] of them would overshoot the budget by a fifth of a second.
pub const METER_EVERY: usize = 16;

/// When a validation must stop: a deadline, a cancellation flag, a work budget, any of them.
/// Cloning shares the flag and the work spent.
#[derive(Debug, Clone, Default)]
pub struct Stop {
    deadline: Option<Instant>,
    cancelled: Arc<AtomicBool>,
    budget: Option<Duration>,
    /// CPU nanoseconds the sweeps under this stop have spent.
    spent_ns: Arc<AtomicU64>,
}

/// Why a validation stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    Deadline,
    Cancelled,
    /// The work budget ([`Stop::with_budget`]) is spent.
    Budget,
}

/// CPU time of the calling thread (Linux, and every Unix with `CLOCK_THREAD_CPUTIME_ID`); elsewhere
/// the time since the process's first call (wall time: an upper bound of the thread's CPU time).
pub fn thread_cpu_time() -> Duration {
    #[cfg(unix)]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant the platform defines.
        // No safe wrapper exists in the dependencies (std has no per-thread CPU clock).
        #[allow(unsafe_code)]
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
        if rc == 0 {
            return Duration::new(
                u64::try_from(ts.tv_sec).unwrap_or(0),
                u32::try_from(ts.tv_nsec).unwrap_or(0),
            );
        }
    }
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    START.get_or_init(Instant::now).elapsed()
}

impl Stop {
    /// Stop at `deadline` (none: only when cancelled).
    pub fn new(deadline: Option<Instant>) -> Self {
        Stop {
            deadline,
            ..Stop::default()
        }
    }

    /// Also stop once the sweeps under this stop have spent `budget` of CPU time (their threads').
    pub fn with_budget(mut self, budget: Duration) -> Self {
        self.budget = Some(budget);
        self
    }

    /// The work budget, if any.
    pub fn budget(&self) -> Option<Duration> {
        self.budget
    }

    /// CPU time the sweeps under this stop have spent so far.
    pub fn spent(&self) -> Duration {
        Duration::from_nanos(self.spent_ns.load(Ordering::Relaxed))
    }

    /// Count `work` as spent (a sweep reports its thread's CPU time as it goes).
    pub fn spend(&self, work: Duration) {
        let ns = u64::try_from(work.as_nanos()).unwrap_or(u64::MAX);
        self.spent_ns.fetch_add(ns, Ordering::Relaxed);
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
        } else if self.budget.is_some_and(|b| self.spent() > b) {
            Some(StopReason::Budget)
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
    /// Refused before any check: the 1 kHz checks would take too many samples.
    #[error(
        "lasts {duration_s} s: {samples} controller samples at 1 kHz; at most {max} ({max_s} s) are checked in one call"
    )]
    TooLong {
        duration_s: f64,
        samples: usize,
        max: usize,
        max_s: f64,
    },
    /// Stopped inside the sweep.
    #[error("stopped ({reason:?}) after {checked} of {count} configurations")]
    Stopped {
        reason: StopReason,
        checked: usize,
        count: usize,
    },
    /// Stopped inside the sweep: the work budget is spent.
    #[error(
        "checking {count} configurations costs more than the work budget of one call ({budget_s} s of CPU): it ran out after {checked} (configurations where the arm folds into itself cost up to 40 times more); send fewer points or a coarser interpolation_resolution"
    )]
    OverBudget {
        budget_s: f64,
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
        let s = Stop::new(None).with_budget(Duration::from_millis(5));
        let clone = s.clone();
        clone.spend(Duration::from_millis(4));
        assert_eq!(s.reason(), None);
        clone.spend(Duration::from_millis(2));
        assert_eq!(s.reason(), Some(StopReason::Budget));
        assert_eq!(s.spent(), Duration::from_millis(6));
    }

    #[test]
    fn the_thread_cpu_clock_counts_this_threads_work_only() {
        let t0 = thread_cpu_time();
        std::thread::sleep(Duration::from_millis(30));
        let slept = thread_cpu_time() - t0;
        let mut x = 0u64;
        let t1 = thread_cpu_time();
        while thread_cpu_time() - t1 < Duration::from_millis(20) {
            x = x.wrapping_add(std::hint::black_box(1));
        }
        assert!(x > 0);
        assert!(
            slept < Duration::from_millis(15),
            "sleeping counted: {slept:?}"
        );
    }
}
