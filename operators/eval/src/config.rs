//! How runs are evaluated: Stellar's `[eval]` table.

use crate::Error;

/// How each row of R is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalMode {
    /// `sim` when a simulator backend knows every task of the dataset, else `offline`.
    #[default]
    Auto,
    /// Closed-loop rollouts in the simulator: success rates.
    Sim,
    /// Action error on each task's held-out demonstrations (lower is better), for data that
    /// has no simulator.
    Offline,
    /// No evaluation: rows of R are empty.
    None,
}

impl EvalMode {
    /// The name in configuration and on the command line.
    pub fn slug(self) -> &'static str {
        match self {
            EvalMode::Auto => "auto",
            EvalMode::Sim => "sim",
            EvalMode::Offline => "offline",
            EvalMode::None => "none",
        }
    }
}

impl std::str::FromStr for EvalMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        [
            EvalMode::Auto,
            EvalMode::Sim,
            EvalMode::Offline,
            EvalMode::None,
        ]
        .into_iter()
        .find(|m| m.slug() == s)
        .ok_or_else(|| format!("unknown evaluation `{s}` (known: auto, sim, offline, none)"))
    }
}

/// Stellar's `[eval]` table.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Rollouts per task and stage (`sim`).
    pub episodes_per_task: usize,
    /// Step limit of one rollout (`sim`).
    pub max_steps: usize,
    /// Actions of each chunk executed before the policy plans again (`sim`; 0: the whole
    /// chunk).
    #[serde(default)]
    pub execute: usize,
    /// Simulator processes a task's rollouts run on side by side (`sim`), answered by the
    /// policy in one batch per round. Results do not depend on it: each episode's noise comes
    /// from its own seed.
    #[serde(default = "default_workers")]
    pub workers: usize,
    /// How rows of R are measured.
    #[serde(default)]
    pub mode: EvalMode,
    /// Fraction of each task's episodes held out for `offline` evaluation: the last ones by
    /// position in the dataset (at least one); they never reach training.
    #[serde(default = "default_holdout")]
    pub holdout: f64,
}

fn default_workers() -> usize {
    1
}

fn default_holdout() -> f64 {
    0.1
}

impl EvalConfig {
    /// The rollouts' step limit and replanning.
    pub fn rollout_spec(&self) -> crate::RolloutSpec {
        crate::RolloutSpec {
            max_steps: self.max_steps,
            execute: self.execute,
        }
    }

    /// Checks every field; errors name the key (`eval.max_steps`, ...).
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |key: &'static str, value: String, reason: &str| Error::Config {
            key,
            value,
            reason: reason.to_string(),
        };
        for (key, v) in [
            ("eval.episodes_per_task", self.episodes_per_task),
            ("eval.max_steps", self.max_steps),
            ("eval.workers", self.workers),
        ] {
            if v == 0 {
                return Err(bad(key, v.to_string(), "must be at least 1"));
            }
        }
        if !(self.holdout.is_finite() && self.holdout > 0.0 && self.holdout < 1.0) {
            return Err(bad(
                "eval.holdout",
                self.holdout.to_string(),
                "must be a fraction in (0, 1)",
            ));
        }
        Ok(())
    }
}

/// How many of a task's `n` episodes `offline` evaluation holds out with `eval.holdout` =
/// `fraction`: `ceil(fraction * n)`, at least 1; an error naming `task` when that leaves
/// nothing to learn from.
pub fn held_out_count(fraction: f64, n: usize, task: &str) -> Result<usize, Error> {
    let k = ((fraction * n as f64).ceil() as usize).max(1);
    if k >= n {
        return Err(Error::Holdout {
            task: task.to_string(),
            message: format!(
                "{n} episode(s): offline evaluation holds out {k} (eval.holdout = {fraction}) \
                 and leaves none to learn from; record more, or evaluate with --eval sim|none"
            ),
        });
    }
    Ok(k)
}
