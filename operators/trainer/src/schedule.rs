//! The learning rate over a task: linear warm-up, then constant or cosine decay.
//!
//! A function of the step index alone (no state), so a run resumed inside a task takes the
//! rate the uninterrupted run took. Every task (and the multitask bound's single pooled stage)
//! runs the schedule from its own step 0, as the optimiser's moments start afresh there too.

use crate::error::{Error, Result};

/// How the rate falls after the warm-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrDecay {
    /// `lr` throughout.
    #[default]
    Constant,
    /// Half a cosine from `lr` to `lr * lr_min_ratio` at the task's last step.
    Cosine,
}

/// The learning-rate schedule of a task: Stellar's `train.warmup_steps`, `train.lr_decay` and
/// `train.lr_min_ratio` (flattened into `[train]`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LrSchedule {
    /// Steps of linear warm-up from `lr / warmup_steps` to `lr` (0: none).
    #[serde(default)]
    pub warmup_steps: usize,
    /// The decay after the warm-up.
    #[serde(default)]
    pub lr_decay: LrDecay,
    /// Final rate of the cosine as a fraction of `lr`.
    #[serde(default)]
    pub lr_min_ratio: f64,
}

impl Default for LrSchedule {
    fn default() -> Self {
        Self {
            warmup_steps: 0,
            lr_decay: LrDecay::Constant,
            lr_min_ratio: 0.0,
        }
    }
}

impl LrSchedule {
    /// Checks the fields against a task of `steps` steps; errors name the key.
    pub fn validate(&self, steps: usize) -> Result<()> {
        let bad = |key: &'static str, value: String, reason: String| {
            Err(Error::Config { key, value, reason })
        };
        if self.warmup_steps >= steps.max(1) {
            return bad(
                "train.warmup_steps",
                self.warmup_steps.to_string(),
                format!("must be below train.steps_per_task ({steps})"),
            );
        }
        if !(0.0..=1.0).contains(&self.lr_min_ratio) {
            return bad(
                "train.lr_min_ratio",
                self.lr_min_ratio.to_string(),
                "must be in [0, 1]".into(),
            );
        }
        Ok(())
    }

    /// The rate of step `step` (0-based) of a task of `steps` steps with peak rate `lr`.
    pub fn rate(&self, lr: f64, step: usize, steps: usize) -> f64 {
        let warm = self.warmup_steps;
        if step < warm {
            return lr * (step + 1) as f64 / warm as f64;
        }
        match self.lr_decay {
            LrDecay::Constant => lr,
            LrDecay::Cosine => {
                let span = steps.saturating_sub(warm + 1).max(1) as f64;
                let progress = ((step - warm) as f64 / span).min(1.0);
                let floor = lr * self.lr_min_ratio;
                floor + (lr - floor) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warm_up_is_linear_and_cosine_ends_at_the_floor() {
        let s = LrSchedule {
            warmup_steps: 10,
            lr_decay: LrDecay::Cosine,
            lr_min_ratio: 0.1,
        };
        assert!((s.rate(1.0, 0, 110) - 0.1).abs() < 1e-12);
        assert!((s.rate(1.0, 9, 110) - 1.0).abs() < 1e-12);
        assert!((s.rate(1.0, 10, 110) - 1.0).abs() < 1e-12);
        // Halfway through the decay: the midpoint of lr and the floor.
        assert!((s.rate(1.0, 60, 111) - 0.55).abs() < 1e-12);
        assert!((s.rate(1.0, 109, 110) - 0.1).abs() < 1e-12);
        let constant = LrSchedule::default();
        assert_eq!(constant.rate(3e-4, 0, 100), 3e-4);
        assert_eq!(constant.rate(3e-4, 99, 100), 3e-4);
    }

    #[test]
    fn validation_names_the_key() {
        let s = LrSchedule {
            warmup_steps: 100,
            ..LrSchedule::default()
        };
        let err = s.validate(100).unwrap_err().to_string();
        assert!(err.contains("train.warmup_steps"), "{err}");
        let s = LrSchedule {
            lr_min_ratio: 2.0,
            ..LrSchedule::default()
        };
        assert!(
            s.validate(100)
                .unwrap_err()
                .to_string()
                .contains("lr_min_ratio")
        );
    }
}
