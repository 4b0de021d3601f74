//! Where a deployment's time comes from, injected so the watchdog's deadlines can be tested:
//! the system's monotonic clock, or a stepped clock (simulated time) that jumps to each
//! deadline.

use std::cell::Cell;
use std::time::{Duration, Instant};

/// A source of time in nanoseconds since the clock's start.
pub trait Clock {
    /// Now.
    fn now_ns(&self) -> u64;
    /// Waits until `t_ns` (returns at once when it has passed).
    fn sleep_until(&self, t_ns: u64);
}

/// The system's monotonic clock; `sleep_until` sleeps.
#[derive(Debug, Clone, Copy)]
pub struct SystemClock {
    start: Instant,
}

impl SystemClock {
    /// A clock whose zero is now.
    pub fn start() -> Self {
        Self {
            start: Instant::now(),
        }
    }
}

impl Clock for SystemClock {
    fn now_ns(&self) -> u64 {
        u64::try_from(self.start.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }

    fn sleep_until(&self, t_ns: u64) {
        let now = self.now_ns();
        if t_ns > now {
            std::thread::sleep(Duration::from_nanos(t_ns - now));
        }
    }
}

/// Simulated time: `sleep_until` jumps to the deadline at once, and [`SteppedClock::advance`]
/// moves time on by hand. A simulator that is not real-time (Meta-World) runs on it, and tests
/// use it to put the watchdog's deadlines at exact ticks.
#[derive(Debug, Default)]
pub struct SteppedClock {
    now: Cell<u64>,
}

impl SteppedClock {
    /// A clock at 0.
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves time on by `ns`.
    pub fn advance(&self, ns: u64) {
        self.now.set(self.now.get().saturating_add(ns));
    }
}

impl Clock for SteppedClock {
    fn now_ns(&self) -> u64 {
        self.now.get()
    }

    fn sleep_until(&self, t_ns: u64) {
        if t_ns > self.now.get() {
            self.now.set(t_ns);
        }
    }
}
