//! What the cells of R measure: closed-loop success, or offline action error.

/// The quantity in every cell of a matrix R.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Measure {
    /// Closed-loop success rate in `[0, 1]` (higher is better): the paper's R.
    #[default]
    SuccessRate,
    /// Offline action error on held-out demonstrations, `>= 0` (lower is better): the mean
    /// squared difference between the policy's chunk and the demonstrated actions.
    ActionError,
    /// Nothing was evaluated (`--eval none`): every cell is missing and the metrics are NaN.
    NotEvaluated,
}

impl Measure {
    /// Whether a larger value is a better one.
    pub fn higher_is_better(self) -> bool {
        self == Measure::SuccessRate
    }

    /// The name used in CSV headers and configuration (`success_rate`, `action_error`).
    pub fn slug(self) -> &'static str {
        match self {
            Measure::SuccessRate => "success_rate",
            Measure::ActionError => "action_error",
            Measure::NotEvaluated => "none",
        }
    }

    /// A label for plots and tables.
    pub fn label(self) -> &'static str {
        match self {
            Measure::SuccessRate => "success rate",
            Measure::ActionError => "action error (MSE, lower is better)",
            Measure::NotEvaluated => "not evaluated",
        }
    }

    /// The titles of the four metrics' columns, each with the direction that is better: the
    /// paper's FWT, NBT, AUC and Final SR for success rates; for action errors what the same
    /// formulas give there: the error on a task right after learning it, the rise of error
    /// after later tasks (forgetting), the mean error over each task's curve, the final mean
    /// error, all lower-is-better.
    pub fn metric_titles(self) -> [&'static str; 4] {
        match self {
            Measure::ActionError => [
                "Error when learned (↓)",
                "Forgetting: error rise (↓)",
                "Mean error (↓)",
                "Final error (↓)",
            ],
            _ => ["FWT (↑)", "NBT (↓)", "AUC (↑)", "Final SR (↑)"],
        }
    }

    /// The four metrics' names without arrows (plot legends, paired differences).
    pub fn metric_names(self) -> [&'static str; 4] {
        match self {
            Measure::ActionError => [
                "Error when learned",
                "Error rise",
                "Mean error",
                "Final error",
            ],
            _ => ["FWT", "NBT", "AUC", "Final SR"],
        }
    }

    /// The four metrics' CSV column names (`fwt` ... for success rates, `error_when_learned`
    /// ... for action errors).
    pub fn metric_slugs(self) -> [&'static str; 4] {
        match self {
            Measure::ActionError => [
                "error_when_learned",
                "error_rise",
                "mean_error",
                "final_error",
            ],
            _ => ["fwt", "nbt", "auc", "final_sr"],
        }
    }

    /// How a metric's value is shown: success rates in percent, errors in their own unit.
    pub fn display_scale(self) -> f64 {
        if self == Measure::ActionError {
            1.0
        } else {
            100.0
        }
    }

    /// The unit of displayed values (`%` for success rates, the error's own for errors).
    pub fn display_unit(self) -> &'static str {
        match self {
            Measure::ActionError => "action error (MSE)",
            _ => "%",
        }
    }

    /// The measure named `slug` ([`Measure::slug`]).
    pub fn from_slug(slug: &str) -> Option<Self> {
        [
            Measure::SuccessRate,
            Measure::ActionError,
            Measure::NotEvaluated,
        ]
        .into_iter()
        .find(|m| m.slug() == slug)
    }

    /// Whether `v` is a value this measure can take.
    pub fn admits(self, v: f64) -> bool {
        match self {
            Measure::SuccessRate => v.is_finite() && (0.0..=1.0).contains(&v),
            Measure::ActionError => v.is_finite() && v >= 0.0,
            Measure::NotEvaluated => false,
        }
    }
}
