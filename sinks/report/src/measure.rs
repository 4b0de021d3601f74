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
