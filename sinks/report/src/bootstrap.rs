//! 95% intervals for the continual-learning metrics, bootstrapped over seeds and over the
//! episodes behind every cell of R, and paired comparisons of two methods. Reports put the
//! Student-t intervals over seeds ([`crate::seeds`]) first: with a handful of seeds this
//! bootstrap cannot see more seed-to-seed spread than those seeds show.
//!
//! A run's [`RunSamples`] keeps, for each cell `R[i][j]`, the per-episode values it is the mean
//! of (each rollout's success as 1 or 0, or each held-out episode's action error), in
//! evaluation-seed order. One bootstrap draw resamples the seeds (runs) with replacement and,
//! inside each drawn run, each cell's episodes with replacement; it computes every run's
//! metrics ([`ClMetrics::from_matrix`]) and averages them over the drawn runs. The interval is
//! the 2.5th to 97.5th percentile of the draws (percentile bootstrap); the point estimate is
//! the plain mean over seeds.
//!
//! Two methods evaluated on the same seeds and the same evaluation episodes are compared
//! pairwise ([`paired_difference`]): each draw uses the same seed indices and the same episode
//! indices for both, so what the two share (a hard scene, a lucky seed) cancels out of the
//! difference, and the interval of `a - b` is narrower than two separate intervals suggest.

use std::path::Path;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::error::{Error, Result};
use crate::matrix::SuccessMatrix;
use crate::measure::Measure;
use crate::metrics::ClMetrics;

/// The per-episode values behind one run's R: `samples[i][j]` for stage `i` and task `j`
/// (empty above the diagonal, where nothing was evaluated). Written beside the run's CSV as
/// `R_<variant>_seed<s>.samples.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunSamples {
    /// What the values measure.
    pub measure: Measure,
    /// Task names, one per column.
    pub tasks: Vec<String>,
    /// Per stage, per task, the per-episode values.
    pub samples: Vec<Vec<Vec<f64>>>,
    /// A joint (multitask) evaluation: one stage, every task.
    #[serde(default)]
    pub joint: bool,
}

/// A 95% interval around a point estimate.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Interval {
    /// The point estimate (the mean over seeds).
    pub mean: f64,
    /// 2.5th percentile of the bootstrap draws.
    pub lo: f64,
    /// 97.5th percentile of the bootstrap draws.
    pub hi: f64,
}

impl Interval {
    /// Whether the interval lies entirely above 0 (a difference that holds), below 0, or
    /// straddles it.
    pub fn sign(&self) -> std::cmp::Ordering {
        if self.lo > 0.0 {
            std::cmp::Ordering::Greater
        } else if self.hi < 0.0 {
            std::cmp::Ordering::Less
        } else {
            std::cmp::Ordering::Equal
        }
    }
}

/// How an interval was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntervalMethod {
    /// Percentile bootstrap over the seeds and the episodes behind every cell of R.
    #[default]
    Bootstrap,
    /// Student-t over the per-seed values ([`crate::seed_intervals`]).
    StudentT,
}

impl IntervalMethod {
    /// What the interval resamples or assumes, for the notes under a table.
    pub fn describe(self) -> &'static str {
        match self {
            IntervalMethod::Bootstrap => {
                "percentile bootstrap, resampling these seeds and the episodes behind every cell of R"
            }
            IntervalMethod::StudentT => "Student-t over the per-seed values",
        }
    }
}

/// The four metrics with their intervals.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MetricIntervals {
    /// Forward transfer.
    pub fwt: Interval,
    /// Negative backward transfer.
    pub nbt: Interval,
    /// Area under the curve.
    pub auc: Interval,
    /// Final success rate (or final action error).
    pub final_sr: Interval,
    /// Bootstrap draws made.
    pub draws: usize,
    /// Seeds (runs) behind it.
    pub seeds: usize,
    /// What the runs' cells measure (the intervals are in its unit).
    #[serde(default)]
    pub measure: Measure,
    /// How the intervals were made.
    #[serde(default)]
    pub method: IntervalMethod,
}

impl MetricIntervals {
    /// The intervals in the order FWT, NBT, AUC, Final SR.
    pub fn as_array(&self) -> [Interval; 4] {
        [self.fwt, self.nbt, self.auc, self.final_sr]
    }
}

impl RunSamples {
    /// The run's R: every cell the mean of its samples.
    pub fn matrix(&self) -> Result<SuccessMatrix> {
        self.matrix_with(|_, _, s| mean(s))
    }

    fn matrix_with(&self, cell: impl Fn(usize, usize, &[f64]) -> f64) -> Result<SuccessMatrix> {
        let origin = "samples";
        if self.joint {
            let row = self.samples.first().map_or(Vec::new(), |r| {
                r.iter().enumerate().map(|(j, s)| cell(0, j, s)).collect()
            });
            return SuccessMatrix::joint_with_measure(
                self.tasks.clone(),
                row,
                self.measure,
                origin,
            );
        }
        let rows = self
            .samples
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let mut row: Vec<Option<f64>> = r
                    .iter()
                    .enumerate()
                    .map(|(j, s)| (!s.is_empty()).then(|| cell(i, j, s)))
                    .collect();
                row.resize(self.tasks.len(), None);
                row
            })
            .collect();
        SuccessMatrix::with_measure(self.tasks.clone(), rows, self.measure, origin)
    }

    /// Reads a samples file; errors name it.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            action: "reading",
            path: path.to_path_buf(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|e| Error::Matrix {
            origin: path.display().to_string(),
            message: format!("not a samples file: {e}"),
        })
    }

    /// Writes the samples as JSON.
    pub fn write(&self, path: &Path) -> Result<()> {
        let json = serde_json::to_vec(self).map_err(|e| Error::Matrix {
            origin: path.display().to_string(),
            message: e.to_string(),
        })?;
        std::fs::write(path, json).map_err(|source| Error::Io {
            action: "writing",
            path: path.to_path_buf(),
            source,
        })
    }
}

fn mean(s: &[f64]) -> f64 {
    s.iter().sum::<f64>() / s.len().max(1) as f64
}

/// The mean metrics of `runs`.
fn mean_metrics(runs: &[ClMetrics]) -> [f64; 4] {
    let mut m = [0.0; 4];
    for r in runs {
        for (acc, v) in m.iter_mut().zip(r.as_array()) {
            *acc += v / runs.len() as f64;
        }
    }
    m
}

/// One resampling: for each drawn run, each cell's episodes drawn with these indices.
struct Draw {
    seeds: Vec<usize>,
    /// Per drawn seed, per stage, per task: episode indices.
    episodes: Vec<Vec<Vec<Vec<usize>>>>,
}

fn draw(runs: &[RunSamples], rng: &mut StdRng) -> Draw {
    let n = runs.len();
    let seeds: Vec<usize> = (0..n).map(|_| rng.random_range(0..n)).collect();
    let episodes = seeds
        .iter()
        .map(|&k| {
            runs[k]
                .samples
                .iter()
                .map(|row| {
                    row.iter()
                        .map(|s| (0..s.len()).map(|_| rng.random_range(0..s.len())).collect())
                        .collect()
                })
                .collect()
        })
        .collect();
    Draw { seeds, episodes }
}

fn metrics_of(runs: &[RunSamples], d: &Draw) -> Result<[f64; 4]> {
    let mut all = Vec::with_capacity(d.seeds.len());
    for (slot, &k) in d.seeds.iter().enumerate() {
        let run = &runs[k];
        let idx = &d.episodes[slot];
        let r = run.matrix_with(|i, j, s| {
            let picked = &idx[i][j];
            picked.iter().map(|&e| s[e]).sum::<f64>() / picked.len().max(1) as f64
        })?;
        all.push(ClMetrics::from_matrix(&r));
    }
    Ok(mean_metrics(&all))
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn intervals(
    point: [f64; 4],
    draws: Vec<[f64; 4]>,
    seeds: usize,
    measure: Measure,
) -> MetricIntervals {
    let n = draws.len();
    let mut out = [Interval {
        mean: 0.0,
        lo: 0.0,
        hi: 0.0,
    }; 4];
    for (k, slot) in out.iter_mut().enumerate() {
        let mut v: Vec<f64> = draws.iter().map(|d| d[k]).filter(|x| !x.is_nan()).collect();
        v.sort_by(f64::total_cmp);
        *slot = Interval {
            mean: point[k],
            lo: percentile(&v, 0.025),
            hi: percentile(&v, 0.975),
        };
    }
    MetricIntervals {
        fwt: out[0],
        nbt: out[1],
        auc: out[2],
        final_sr: out[3],
        draws: n,
        seeds,
        measure,
        method: IntervalMethod::Bootstrap,
    }
}

fn point(runs: &[RunSamples]) -> Result<[f64; 4]> {
    let m: Vec<ClMetrics> = runs
        .iter()
        .map(|r| Ok(ClMetrics::from_matrix(&r.matrix()?)))
        .collect::<Result<_>>()?;
    Ok(mean_metrics(&m))
}

/// 95% intervals of the mean metrics of `runs` (one per seed), from `draws` bootstrap draws
/// seeded `seed` (the same seed, the same intervals).
pub fn bootstrap_metrics(runs: &[RunSamples], draws: usize, seed: u64) -> Result<MetricIntervals> {
    if runs.is_empty() {
        return Err(Error::Matrix {
            origin: "bootstrap".into(),
            message: "no runs".into(),
        });
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(draws);
    for _ in 0..draws {
        let d = draw(runs, &mut rng);
        out.push(metrics_of(runs, &d)?);
    }
    Ok(intervals(point(runs)?, out, runs.len(), runs[0].measure))
}

/// 95% intervals of the difference `a - b` of two methods' mean metrics, paired: `a[k]` and
/// `b[k]` ran with the same seed and were evaluated on the same episodes, so each draw uses the
/// same seed and episode indices for both. Errors when the runs do not pair (different seed
/// counts, stages, tasks or episode counts).
pub fn paired_difference(
    a: &[RunSamples],
    b: &[RunSamples],
    draws: usize,
    seed: u64,
) -> Result<MetricIntervals> {
    let unpaired = |message: String| Error::Matrix {
        origin: "paired comparison".into(),
        message,
    };
    if a.len() != b.len() || a.is_empty() {
        return Err(unpaired(format!(
            "{} runs against {}: pair them seed by seed",
            a.len(),
            b.len()
        )));
    }
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        let shape = |r: &RunSamples| -> Vec<Vec<usize>> {
            r.samples
                .iter()
                .map(|row| row.iter().map(Vec::len).collect())
                .collect()
        };
        if x.tasks != y.tasks || shape(x) != shape(y) || x.measure != y.measure {
            return Err(unpaired(format!(
                "run {k}: the two methods were not evaluated on the same tasks and episodes"
            )));
        }
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(draws);
    for _ in 0..draws {
        let d = draw(a, &mut rng);
        let (ma, mb) = (metrics_of(a, &d)?, metrics_of(b, &d)?);
        out.push(std::array::from_fn(|k| ma[k] - mb[k]));
    }
    let (pa, pb) = (point(a)?, point(b)?);
    Ok(intervals(
        std::array::from_fn(|k| pa[k] - pb[k]),
        out,
        a.len(),
        a[0].measure,
    ))
}

/// A paired comparison `a - b` of two methods: the t interval over per-seed differences (the
/// headline; `None` with one seed) and the paired bootstrap over seeds and episodes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Comparison {
    /// Student-t over the per-seed differences.
    pub seed_t: Option<MetricIntervals>,
    /// Paired percentile bootstrap ([`paired_difference`]).
    pub bootstrap: MetricIntervals,
}

/// Compares `a - b` seed by seed ([`Comparison`]); errors as [`paired_difference`] does.
pub fn compare(a: &[RunSamples], b: &[RunSamples], draws: usize, seed: u64) -> Result<Comparison> {
    let bootstrap = paired_difference(a, b, draws, seed)?;
    let per_seed = |runs: &[RunSamples]| -> Result<Vec<ClMetrics>> {
        runs.iter()
            .map(|r| Ok(ClMetrics::from_matrix(&r.matrix()?)))
            .collect()
    };
    let seed_t = crate::seeds::paired_seed_intervals(&per_seed(a)?, &per_seed(b)?);
    Ok(Comparison { seed_t, bootstrap })
}
