//! The watchdog: how old the newest fresh observation is, against the two deadlines of
//! [`SafetyConfig`] (hold, then stop). Fresh means the robot's own stamp advanced: a state
//! that repeats the last stamp (a bridge forwarding a stuck state) or goes back (reordered
//! datagrams, a restarted clock) is no observation, however recently it arrived.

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

/// Whether an arriving observation counts ([`Watchdog::observe`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arrival {
    /// Its stamp is later than every earlier one's: it counts.
    Fresh,
    /// Its stamp is not later than `last_stamp_ns`, the newest counted: it does not count.
    Stale {
        /// The newest stamp that counted.
        last_stamp_ns: u64,
    },
}

/// Tracks when the last fresh observation arrived, and the robot's newest stamp.
#[derive(Clone, Debug)]
pub struct Watchdog {
    hold_after_ns: u64,
    stop_after_ns: u64,
    last_ns: u64,
    last_stamp_ns: Option<u64>,
}

impl Watchdog {
    /// A watchdog with `config`'s deadlines, counting from `start_ns` (a deployment that never
    /// hears from its robot holds, then stops, as if it had heard at the start).
    pub fn new(config: &SafetyConfig, start_ns: u64) -> Self {
        Self {
            hold_after_ns: config.hold_after_ms.saturating_mul(1_000_000),
            stop_after_ns: config.stop_after_ms.saturating_mul(1_000_000),
            last_ns: start_ns,
            last_stamp_ns: None,
        }
    }

    /// An observation stamped `stamp_ns` by the robot arrived at `now_ns` (the deployment's
    /// clock): fresh, and the deadlines count from `now_ns`, only when its stamp is later
    /// than every one before it.
    pub fn observe(&mut self, now_ns: u64, stamp_ns: u64) -> Arrival {
        if let Some(last) = self.last_stamp_ns
            && stamp_ns <= last
        {
            return Arrival::Stale {
                last_stamp_ns: last,
            };
        }
        self.last_stamp_ns = Some(stamp_ns);
        self.last_ns = self.last_ns.max(now_ns);
        Arrival::Fresh
    }

    /// The newest stamp that counted, if any did.
    pub fn last_stamp_ns(&self) -> Option<u64> {
        self.last_stamp_ns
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

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn only_an_advancing_stamp_is_fresh() {
        let cfg = SafetyConfig {
            hold_after_ms: 100,
            stop_after_ms: 300,
            ..SafetyConfig::default()
        };
        let mut w = Watchdog::new(&cfg, 0);
        assert_eq!(w.observe(10 * MS, 5), Arrival::Fresh);
        assert_eq!(w.observe(50 * MS, 6), Arrival::Fresh);
        // The same stamp again (a stuck bridge), then an older one (reordered): neither
        // refreshes the deadlines, however recently they arrived.
        assert_eq!(w.observe(120 * MS, 6), Arrival::Stale { last_stamp_ns: 6 });
        assert_eq!(w.observe(200 * MS, 3), Arrival::Stale { last_stamp_ns: 6 });
        assert_eq!(w.check(149 * MS), Freshness::Fresh);
        assert_eq!(w.check(150 * MS), Freshness::Hold);
        assert_eq!(w.check(350 * MS), Freshness::Stop);
        assert_eq!(w.last_stamp_ns(), Some(6));
        // A later stamp counts again.
        assert_eq!(w.observe(360 * MS, 7), Arrival::Fresh);
        assert_eq!(w.check(360 * MS), Freshness::Fresh);
    }
}
