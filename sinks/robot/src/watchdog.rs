//! The watchdog: how old the newest observation is, against the two deadlines of
//! [`SafetyConfig`] (hold, then stop).

use crate::safety_config::SafetyConfig;

/// What the age of the newest observation allows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Freshness {
    /// Younger than `hold_after`: the policy's commands go out.
    Fresh,
    /// At least `hold_after` old: hold the last safe position.
    Hold,
    /// At least `stop_after` old: stop, the e-stop latched.
    Stop,
}

/// Tracks when the last fresh observation arrived.
#[derive(Clone, Debug)]
pub struct Watchdog {
    hold_after_ns: u64,
    stop_after_ns: u64,
    last_ns: u64,
}

impl Watchdog {
    /// A watchdog with `config`'s deadlines, counting from `start_ns` (a deployment that never
    /// hears from its robot holds, then stops, as if it had heard at the start).
    pub fn new(config: &SafetyConfig, start_ns: u64) -> Self {
        Self {
            hold_after_ns: config.hold_after_ms.saturating_mul(1_000_000),
            stop_after_ns: config.stop_after_ms.saturating_mul(1_000_000),
            last_ns: start_ns,
        }
    }

    /// A fresh observation arrived at `now_ns`.
    pub fn observed(&mut self, now_ns: u64) {
        self.last_ns = self.last_ns.max(now_ns);
    }

    /// Nanoseconds since the last fresh observation.
    pub fn age_ns(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.last_ns)
    }

    /// What the observation's age at `now_ns` allows.
    pub fn check(&self, now_ns: u64) -> Freshness {
        let age = self.age_ns(now_ns);
        if age >= self.stop_after_ns {
            Freshness::Stop
        } else if age >= self.hold_after_ns {
            Freshness::Hold
        } else {
            Freshness::Fresh
        }
    }
}
