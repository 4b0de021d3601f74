//! The continual-learning success matrix R.

use crate::error::{Error, Result};
use crate::measure::Measure;

/// Success rates of a continual run: `R[i][j]` is the success on task `j` after learning `i + 1`
/// tasks (the paper's `R_{i,j}` "after learning i tasks", 1-based).
///
/// A run in progress has fewer rows than tasks. Cells above the diagonal (tasks not learned yet)
/// may be missing; the diagonal and everything below it must be present, because every metric
/// reads them.
///
/// A *joint* matrix ([`SuccessMatrix::joint`]) is the multitask upper bound's: one model trained
/// on all tasks at once, so a single row, the evaluation of every task after that one stage.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SuccessMatrix {
    tasks: Vec<String>,
    rows: Vec<Vec<Option<f64>>>,
    #[serde(default)]
    joint: bool,
    /// What the cells measure (success rate unless said otherwise).
    #[serde(default)]
    measure: Measure,
}

impl SuccessMatrix {
    /// Builds a matrix of success rates, checking its shape and values. `origin` names the
    /// source in errors.
    pub fn new(tasks: Vec<String>, rows: Vec<Vec<Option<f64>>>, origin: &str) -> Result<Self> {
        Self::with_measure(tasks, rows, Measure::SuccessRate, origin)
    }

    /// Builds a matrix whose cells measure `measure`, checking its shape and values.
    pub fn with_measure(
        tasks: Vec<String>,
        rows: Vec<Vec<Option<f64>>>,
        measure: Measure,
        origin: &str,
    ) -> Result<Self> {
        let fail = |message: String| Error::Matrix {
            origin: origin.to_string(),
            message,
        };
        if tasks.is_empty() {
            return Err(fail("no tasks (no columns)".into()));
        }
        if rows.is_empty() {
            return Err(fail("no learning stages (no rows)".into()));
        }
        if rows.len() > tasks.len() {
            return Err(fail(format!(
                "{} learning stages (rows) but only {} tasks (columns): a success matrix has at most one row per task",
                rows.len(),
                tasks.len()
            )));
        }
        for (i, row) in rows.iter().enumerate() {
            if row.len() != tasks.len() {
                return Err(fail(format!(
                    "row {} (stage {}) has {} cells, expected {} (one per task)",
                    i + 1,
                    i + 1,
                    row.len(),
                    tasks.len()
                )));
            }
            for (j, cell) in row.iter().enumerate() {
                match cell {
                    Some(v) if !measure.admits(*v) => {
                        return Err(fail(format!(
                            "row {}, column {} ({}): {v} is not a {} ({})",
                            i + 1,
                            j + 1,
                            tasks[j],
                            measure.slug(),
                            if measure.higher_is_better() {
                                "a rate in [0, 1]"
                            } else {
                                "a finite number >= 0"
                            }
                        )));
                    }
                    None if j <= i && measure != Measure::NotEvaluated => {
                        return Err(fail(format!(
                            "row {}, column {} ({}): missing, but tasks already learned must be evaluated",
                            i + 1,
                            j + 1,
                            tasks[j]
                        )));
                    }
                    _ => {}
                }
            }
        }
        Ok(Self {
            tasks,
            rows,
            joint: false,
            measure,
        })
    }

    /// The matrix of a joint (multitask) run: the success on every task of one model trained
    /// on all of them at once; `row` has one rate per task. `origin` names the source in errors.
    pub fn joint(tasks: Vec<String>, row: Vec<f64>, origin: &str) -> Result<Self> {
        Self::joint_with_measure(tasks, row, Measure::SuccessRate, origin)
    }

    /// [`SuccessMatrix::joint`] with cells measuring `measure`.
    pub fn joint_with_measure(
        tasks: Vec<String>,
        row: Vec<f64>,
        measure: Measure,
        origin: &str,
    ) -> Result<Self> {
        let mut r = Self::with_measure(
            tasks,
            vec![row.into_iter().map(Some).collect()],
            measure,
            origin,
        )?;
        r.joint = true;
        Ok(r)
    }

    /// What the cells measure.
    pub fn measure(&self) -> Measure {
        self.measure
    }

    /// Whether this is a joint (multitask) evaluation rather than a continual run.
    pub fn is_joint(&self) -> bool {
        self.joint
    }

    /// Builds a full matrix from plain numbers with tasks named `task_1`, `task_2`, ...
    pub fn from_rows(rows: &[Vec<f64>]) -> Result<Self> {
        let m = rows.first().map_or(0, Vec::len);
        let tasks = (1..=m).map(|j| format!("task_{j}")).collect();
        let rows = rows
            .iter()
            .map(|r| r.iter().copied().map(Some).collect())
            .collect();
        Self::new(tasks, rows, "matrix")
    }

    /// Task names, one per column, in learning order.
    pub fn tasks(&self) -> &[String] {
        &self.tasks
    }

    /// Number of learning stages recorded (rows): the `M` of the metrics.
    pub fn stages(&self) -> usize {
        self.rows.len()
    }

    /// `R[i][j]`, 0-based, if it was evaluated.
    pub fn get(&self, i: usize, j: usize) -> Option<f64> {
        self.rows.get(i).and_then(|r| r.get(j)).copied().flatten()
    }

    /// `R[i][j]` for a cell on or below the diagonal, which `new` guarantees is present.
    pub(crate) fn learned(&self, i: usize, j: usize) -> f64 {
        debug_assert!(j <= i);
        self.rows[i][j].unwrap_or(f64::NAN)
    }

    /// The rows, `None` where a cell was not evaluated.
    pub fn rows(&self) -> &[Vec<Option<f64>>] {
        &self.rows
    }
}
