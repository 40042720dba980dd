//! The service's integration tests that compare process-wide state exactly (the Prometheus recorder
//! is installed once per process: counters and the in-flight gauge see every server in it), so they
//! run one at a time: each test holds [`serial`] for its whole run. One binary for all of them, beside
//! `tests/service/` (which runs side by side).

// A std Mutex held across awaits on purpose: it serialises whole tests (the tests run on separate
// runtimes, so no await in them can deadlock on it).
#![allow(clippy::await_holding_lock)]

#[path = "../common/mod.rs"]
mod common;

mod auth;
mod fuzz;
mod metrics;
mod overload;
mod shutdown;

use std::sync::{Mutex, MutexGuard};

/// Held for a whole test: no two tests of this binary run at once. A test that failed while holding
/// it leaves it poisoned; the next one still runs (the failure is already reported).
pub fn serial() -> MutexGuard<'static, ()> {
    static SERIAL: Mutex<()> = Mutex::new(());
    SERIAL
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}
