//! What the safety layer enforces beyond the embodiment's joint limits: the acceleration limit
//! and the watchdog's two deadlines. The `[safety]` table of a deployment, or a `--safety`
//! TOML file.

use std::path::Path;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The safety layer's settings. Position, velocity and acceleration limits are the
/// embodiment's (the G1's position and velocity limits from its URDF, its acceleration limits
/// a documented default, [`crate::Embodiment::agibot_g1`]); these tighten them and set the
/// watchdog's deadlines.
///
/// Defaults (the G1 at its 30 Hz control rate):
/// - `velocity_ramp_s = 0.1`: a joint may go from rest to its velocity limit in no less than
///   0.1 s, so its acceleration is at most `max_velocity / 0.1` (31.4 rad/s² for the G1's arm
///   joints, 3.14 rad/s; 20 /s² for its grippers, 2 /s), and at most the embodiment's own
///   `max_acceleration` where it gives one (the tighter applies: a configuration never
///   loosens the robot's limit). For the built-in G1 the two agree. 0 adds no limit beyond
///   the embodiment's.
/// - `hold_after_ms = 100` (three control periods): no fresh observation for this long and
///   the robot comes to rest and holds (commands from the policy are not sent). Fresh means
///   the robot's own stamp advanced: a repeated or older state is no observation.
/// - `stop_after_ms = 500`: no fresh observation for this long and the deployment stops, the
///   e-stop engaged (latched: nothing is sent until a reset).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Shortest time from rest to a joint's velocity limit, in seconds: an acceleration limit
    /// of `max_velocity / velocity_ramp_s` on every joint, beside the embodiment's own
    /// (0: the embodiment's alone).
    pub velocity_ramp_s: f64,
    /// Hold the last safe position after this long without a fresh observation (ms).
    pub hold_after_ms: u64,
    /// Stop and latch the e-stop after this long without a fresh observation (ms).
    pub stop_after_ms: u64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            velocity_ramp_s: 0.1,
            hold_after_ms: 100,
            stop_after_ms: 500,
        }
    }
}

impl SafetyConfig {
    /// Parses a `--safety` TOML file's text (`origin` names it in errors) and validates it.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Self> {
        let cfg: Self = toml::from_str(text).map_err(|source| Error::Toml {
            path: origin.to_path_buf(),
            source: Box::new(source),
        })?;
        cfg.validate_as(&origin.display().to_string())?;
        Ok(cfg)
    }

    /// Loads and validates a `--safety` TOML file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            action: "read safety configuration",
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Checks every field: a finite, non-negative ramp; `0 < hold_after_ms <= stop_after_ms`.
    pub fn validate(&self) -> Result<()> {
        self.validate_as("built-in")
    }

    /// [`Self::validate`], errors naming `origin` (the file, or `config.toml [safety]`).
    pub fn validate_as(&self, origin: &str) -> Result<()> {
        let bad = |field: &str, message: String| Error::Config {
            origin: origin.to_string(),
            field: field.to_string(),
            message,
        };
        if !(self.velocity_ramp_s.is_finite() && self.velocity_ramp_s >= 0.0) {
            return Err(bad(
                "velocity_ramp_s",
                format!(
                    "must be a non-negative number of seconds, got {}",
                    self.velocity_ramp_s
                ),
            ));
        }
        if self.hold_after_ms == 0 {
            return Err(bad("hold_after_ms", "must be at least 1".into()));
        }
        if self.stop_after_ms < self.hold_after_ms {
            return Err(bad(
                "stop_after_ms",
                format!(
                    "{} is before hold_after_ms = {}: the robot must hold before it stops",
                    self.stop_after_ms, self.hold_after_ms
                ),
            ));
        }
        Ok(())
    }

    /// The hold deadline.
    pub fn hold_after(&self) -> Duration {
        Duration::from_millis(self.hold_after_ms)
    }

    /// The stop deadline.
    pub fn stop_after(&self) -> Duration {
        Duration::from_millis(self.stop_after_ms)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn defaults_are_valid_and_a_file_overrides_them() {
        SafetyConfig::default().validate().unwrap();
        let cfg =
            SafetyConfig::from_toml_str("hold_after_ms = 50\n", Path::new("safety.toml")).unwrap();
        assert_eq!(cfg.hold_after(), Duration::from_millis(50));
        assert_eq!(cfg.stop_after_ms, 500);
    }

    #[test]
    fn bad_values_name_the_file_and_field() {
        let err = SafetyConfig::from_toml_str(
            "hold_after_ms = 600\nstop_after_ms = 300\n",
            Path::new("robots/safety.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("robots/safety.toml") && err.contains("stop_after_ms"),
            "{err}"
        );
        let err = SafetyConfig::from_toml_str("hold_afte_ms = 5\n", Path::new("s.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("s.toml") && err.contains("hold_afte_ms"),
            "{err}"
        );
        let err = SafetyConfig::from_toml_str("velocity_ramp_s = -1.0\n", Path::new("s.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("velocity_ramp_s"), "{err}");
    }
}
