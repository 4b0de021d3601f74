//! Memoized variational Bayes over batches (Hughes & Sudderth 2013; paper Appendix B.2).
//!
//! Every batch's sufficient statistics are memoized. Visiting batch b runs the local step on it
//! under the current global posterior, replaces its memoized summary
//! (`SS = SS - SS_old[b] + SS_new[b]`) and runs the global step. After each lap the moves of
//! [`crate::moves`] run (birth, merge, delete, reorder by size), each kept only if the
//! whole-data ELBO rises. A new task's latents (Algorithm 2) arrive as new batches: the old
//! batches and components persist, and births add components for what they do not explain.

use ndarray::{Array2, ArrayView2, Axis, s};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;

use crate::config::{KnowledgeConfig, RefineScope, SweepScope};
use crate::error::{Error, Result};
use crate::obs::Prior;
use crate::slots::ComponentSlots;
use crate::summary::Summary;
use crate::vb::{DpmmModel, ElboTerms, IterRecord, check_batch, check_resp};

/// Responsibility above which a point counts as a component's for
/// [`RefineScope::Touched`]: a batch holding no such point is left as it is by a move's
/// refinement sweeps on that component.
pub const TOUCH_RESP: f64 = 1e-3;

/// One memoized batch: its points, the responsibilities of its last visit and their summary.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Batch {
    /// Points, N_b x D.
    pub x: Array2<f64>,
    /// Responsibilities of the last visit, N_b x K.
    pub resp: Array2<f64>,
    /// Summary of those responsibilities.
    pub ss: Summary,
}

/// A complete variational state (used for the current one and for move proposals).
#[derive(Clone, Debug)]
pub(crate) struct State {
    pub(crate) resp: Vec<Array2<f64>>,
    pub(crate) ss: Vec<Summary>,
    pub(crate) total: Summary,
    pub(crate) model: DpmmModel,
    pub(crate) elbo: ElboTerms,
}

/// The memoVB engine of a DP mixture.
#[derive(Debug)]
pub struct MemoVb {
    pub(crate) cfg: KnowledgeConfig,
    pub(crate) prior: Prior,
    pub(crate) batches: Vec<Batch>,
    pub(crate) total: Summary,
    pub(crate) model: Option<DpmmModel>,
    pub(crate) elbo: Option<ElboTerms>,
    pub(crate) history: Vec<IterRecord>,
    /// ELBO after every global step (batch visits, refinements, accepted moves) since data were
    /// last added, in order.
    pub(crate) trace: Vec<f64>,
    pub(crate) rng: StdRng,
    pub(crate) laps_done: usize,
    pub(crate) version: u64,
    /// Counts of components whose birth was refused (not retried while unchanged).
    pub(crate) birth_failed: Vec<f64>,
    /// Stable id of every component, in position order (see [`crate::slots`]).
    pub(crate) ids: Vec<u64>,
    /// The next id to hand out (ids are never reused).
    pub(crate) next_id: u64,
    /// The policy table's rows held by the components.
    pub(crate) slots: ComponentSlots,
    /// Each component's slot, in position order (the last [`MemoVb::sync_slots`]).
    pub(crate) slot_of: Vec<Option<usize>>,
    /// A state saved before components had ids: slots are assigned positionally (the old
    /// meaning of the table's rows) once the table's size is known.
    pub(crate) positional_slots: bool,
    /// The batches the data of the current round went into (added or replaced): what laps
    /// after a round's first visit under [`SweepScope::Round`].
    pub(crate) round: Vec<usize>,
}

/// What one lap did.
#[derive(Clone, Debug, PartialEq)]
pub struct LapReport {
    /// Lap index (0-based, across warm starts).
    pub lap: usize,
    /// K after the lap and its moves.
    pub k: usize,
    /// ELBO after the lap and its moves.
    pub elbo: ElboTerms,
    /// Accepted moves.
    pub moves: Vec<String>,
    /// Largest change of a count N_k over the lap (infinite when K changed).
    pub max_count_change: f64,
}

pub(crate) fn sum_summaries(
    ss: &[Summary],
    kind: crate::config::ObsKind,
    k: usize,
    d: usize,
) -> Result<Summary> {
    let mut total = Summary::zeros(kind, k, d);
    for s in ss {
        total.add_assign(s)?;
    }
    Ok(total)
}

impl MemoVb {
    /// An empty engine for D-dimensional latents.
    pub fn new(cfg: KnowledgeConfig, d: usize) -> Result<Self> {
        cfg.validate()?;
        if d == 0 {
            return Err(Error::input("latents must have D >= 1 dimensions"));
        }
        let prior = Prior::new(cfg.obs, d, cfg.sf, cfg.kappa0);
        let rng = StdRng::seed_from_u64(cfg.seed);
        Ok(Self {
            total: Summary::zeros(cfg.obs, 0, d),
            cfg,
            prior,
            batches: Vec::new(),
            model: None,
            elbo: None,
            history: Vec::new(),
            trace: Vec::new(),
            rng,
            laps_done: 0,
            version: 0,
            birth_failed: Vec::new(),
            ids: Vec::new(),
            next_id: 0,
            slots: ComponentSlots::default(),
            slot_of: Vec::new(),
            positional_slots: false,
            round: Vec::new(),
        })
    }

    /// Stable ids of the components, in position order (see [`crate::slots`]).
    pub fn component_ids(&self) -> &[u64] {
        &self.ids
    }

    /// Each component's row of the policy's knowledge-embedding table (None: not among the
    /// heaviest the table has room for), in position order.
    pub fn component_slots(&self) -> &[Option<usize>] {
        &self.slot_of
    }

    /// The slot table (capacity and who holds what).
    pub fn slot_table(&self) -> &ComponentSlots {
        &self.slots
    }

    /// Sets the number of rows of the policy's knowledge-embedding table (its
    /// `knowledge.max_components`; None: unbounded) and re-assigns the slots. Components that
    /// hold a slot below the new capacity and stay among the heaviest keep it.
    pub fn set_slot_capacity(&mut self, capacity: Option<usize>) {
        self.slots.capacity = capacity;
        self.sync_slots();
    }

    /// `n` fresh ids (births).
    pub(crate) fn fresh_ids(&mut self, n: usize) -> Vec<u64> {
        let out: Vec<u64> = (self.next_id..self.next_id + n as u64).collect();
        self.next_id += n as u64;
        out
    }

    /// Re-assigns the slots from the current model's stick weights.
    pub(crate) fn sync_slots(&mut self) {
        let Some(model) = self.model.as_ref() else {
            return;
        };
        let w = model.sticks.expected_weights().to_vec();
        if self.ids.len() != w.len() {
            // Only a first batch (K from 0) or initial responsibilities get here.
            let k = w.len();
            self.ids = self.fresh_ids(k);
        }
        self.slot_of = if self.positional_slots {
            self.slots.assign_positional(&self.ids, &w)
        } else {
            self.slots.assign(&self.ids, &w)
        };
    }

    /// Fits `x` from K = 1: splits it into `cfg.batches` batches (a seeded shuffle), then runs
    /// up to `cfg.laps` laps.
    pub fn fit(cfg: KnowledgeConfig, x: ArrayView2<f64>) -> Result<Self> {
        let mut m = Self::new(cfg, x.ncols())?;
        m.add_data(x)?;
        m.run_laps()?;
        Ok(m)
    }

    /// Dimension D.
    pub fn d(&self) -> usize {
        self.prior.d
    }

    /// The configuration.
    pub fn config(&self) -> &KnowledgeConfig {
        &self.cfg
    }

    /// The prior.
    pub fn prior(&self) -> &Prior {
        &self.prior
    }

    /// Current model (None before any data).
    pub fn model(&self) -> Option<&DpmmModel> {
        self.model.as_ref()
    }

    /// Current whole-data ELBO.
    pub fn elbo(&self) -> Option<ElboTerms> {
        self.elbo
    }

    /// Current number of components (0 before any data).
    pub fn k(&self) -> usize {
        self.model.as_ref().map_or(0, DpmmModel::k)
    }

    /// The global summary (sum of the memoized batch summaries).
    pub fn total(&self) -> &Summary {
        &self.total
    }

    /// The memoized batches.
    pub fn batches(&self) -> &[Batch] {
        &self.batches
    }

    /// Per-lap history.
    pub fn history(&self) -> &[IterRecord] {
        &self.history
    }

    /// ELBO after every global step, in order.
    pub fn elbo_trace(&self) -> &[f64] {
        &self.trace
    }

    /// How many times the knowledge space changed (bumped by every lap).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Splits `x` into `cfg.batches` batches (seeded shuffle) and adds them.
    pub fn add_data(&mut self, x: ArrayView2<f64>) -> Result<()> {
        check_batch(x, self.d(), "add_data")?;
        let n = x.nrows();
        let nb = self.cfg.batches.min(n);
        self.round.clear();
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut self.rng);
        for b in 0..nb {
            let idx: Vec<usize> = order.iter().copied().skip(b).step_by(nb).collect();
            self.add_batch(x.select(Axis(0), &idx).view())?;
        }
        Ok(())
    }

    /// Adds one batch. With no model yet, it starts from K = 1; otherwise (warm start,
    /// Algorithm 2) the current components explain it by a local step, and the next laps' births
    /// add components for what they do not.
    pub fn add_batch(&mut self, x: ArrayView2<f64>) -> Result<()> {
        check_batch(x, self.d(), "add_batch")?;
        let resp = match &self.model {
            None => Array2::ones((x.nrows(), 1)),
            Some(m) => m.local_step(x)?,
        };
        self.push_batch(x, resp)
    }

    /// Adds one batch with given initial responsibilities (all batches must agree on K).
    pub fn add_batch_with_resp(&mut self, x: ArrayView2<f64>, resp: ArrayView2<f64>) -> Result<()> {
        check_batch(x, self.d(), "add_batch_with_resp")?;
        check_resp(resp, x.nrows())?;
        if self.model.is_some() && resp.ncols() != self.k() {
            return Err(Error::input(format!(
                "initial responsibilities have K = {} but the model has K = {}",
                resp.ncols(),
                self.k()
            )));
        }
        self.push_batch(x, resp.to_owned())
    }

    fn push_batch(&mut self, x: ArrayView2<f64>, resp: Array2<f64>) -> Result<()> {
        let ss = Summary::from_resp(self.cfg.obs, x, resp.view())?;
        self.round.push(self.batches.len());
        self.batches.push(Batch {
            x: x.to_owned(),
            resp,
            ss,
        });
        // New data change the objective itself: the trace restarts, refused births may work now.
        self.trace.clear();
        self.birth_failed.clear();
        self.global_from_batches()
    }

    /// Global summary as the sum of the memoized summaries, then the global step.
    fn global_from_batches(&mut self) -> Result<()> {
        let k = self.batches.first().map_or(0, |b| b.ss.k());
        let ss: Vec<Summary> = self.batches.iter().map(|b| b.ss.clone()).collect();
        // Summing afresh (rather than SS - old + new in place) keeps float drift out of counts.
        self.total = sum_summaries(&ss, self.cfg.obs, k, self.d())?;
        let model =
            DpmmModel::global_step(&self.prior, self.cfg.gamma1, self.cfg.gamma0, &self.total)?;
        let elbo = model.elbo(&self.total)?;
        self.trace.push(elbo.total);
        self.model = Some(model);
        self.elbo = Some(elbo);
        if self.ids.len() != k {
            self.sync_slots();
        }
        Ok(())
    }

    fn require_model(&self) -> Result<&DpmmModel> {
        self.model
            .as_ref()
            .ok_or_else(|| Error::input("no data: add a batch before fitting"))
    }

    /// Visits batch `b`: local step, replace its memoized summary, global step.
    pub fn visit_batch(&mut self, b: usize) -> Result<()> {
        let model = self.require_model()?;
        let batch = self.batches.get(b).ok_or_else(|| {
            Error::input(format!("no batch {b} (there are {})", self.batches.len()))
        })?;
        let (resp, ss) = model.summarize(batch.x.view())?;
        let batch = &mut self.batches[b];
        batch.resp = resp;
        batch.ss = ss;
        self.global_from_batches()
    }

    /// One lap: every batch visited in order, then the moves (if enabled).
    pub fn lap(&mut self) -> Result<LapReport> {
        self.lap_over(true)
    }

    /// One lap visiting every batch (`all`) or, under [`SweepScope::Round`], only the current
    /// round's batches, then the moves.
    fn lap_over(&mut self, all: bool) -> Result<LapReport> {
        let before = self.total.n.clone();
        let visit: Vec<usize> = if all || self.cfg.sweep == SweepScope::All {
            (0..self.batches.len()).collect()
        } else {
            self.round.clone()
        };
        for b in visit {
            self.visit_batch(b)?;
        }
        let mut moves = Vec::new();
        if self.cfg.moves {
            moves = self.run_moves()?;
        }
        let elbo = self.elbo.ok_or_else(|| Error::input("no data"))?;
        let max_count_change = if self.total.n.len() == before.len() {
            self.total
                .n
                .iter()
                .zip(before.iter())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        } else {
            f64::INFINITY
        };
        // Components have moved: from here on slots follow ids, also for a v1 state.
        self.positional_slots = false;
        self.sync_slots();
        let lap = self.laps_done;
        self.laps_done += 1;
        self.version += 1;
        self.history.push(IterRecord {
            iter: lap,
            k: self.k(),
            n_k: self.total.n.to_vec(),
            elbo,
            moves: moves.clone(),
        });
        Ok(LapReport {
            lap,
            k: self.k(),
            elbo,
            moves,
            max_count_change,
        })
    }

    /// Up to `cfg.laps` laps, stopping early once a lap accepts no move and moves no count by
    /// more than `cfg.count_tol`, or changes the ELBO by less than `cfg.elbo_tol` of its
    /// magnitude. The first lap visits every batch; the others every batch too, or under
    /// [`SweepScope::Round`] only those the round's data went into (the moves still judge and
    /// change all of them).
    pub fn run_laps(&mut self) -> Result<Vec<LapReport>> {
        self.require_model()?;
        let mut out = Vec::new();
        let mut last = self.elbo.map(|e| e.total);
        for i in 0..self.cfg.laps {
            let r = self.lap_over(i == 0)?;
            let change = last.map_or(f64::INFINITY, |l| (r.elbo.total - l).abs());
            let settled = r.max_count_change < self.cfg.count_tol
                || change < self.cfg.elbo_tol * r.elbo.total.abs();
            let done = r.moves.is_empty() && settled;
            last = Some(r.elbo.total);
            out.push(r);
            if done {
                break;
            }
        }
        Ok(out)
    }

    /// Algorithm 2, line "update knowledge parameters" for a new task: its latents arrive as
    /// new batches, the old components persist, births add new ones; then up to `cfg.laps` laps.
    pub fn warm_start(&mut self, x: ArrayView2<f64>) -> Result<Vec<LapReport>> {
        self.add_data(x)?;
        self.run_laps()
    }

    /// Replaces the points of batches `ids` with `x` (split evenly across them, in order),
    /// then runs up to `cfg.laps` laps. The trainer re-encodes a task's knowledge buffer with
    /// a VAE that has moved on since the task's first update: each of the task's batches
    /// retracts its old summary and adds the new one (memoVB's `SS - SS_old[b] + SS_new[b]`),
    /// while other tasks' batches stay as memoized.
    pub fn replace_batches(&mut self, ids: &[usize], x: ArrayView2<f64>) -> Result<Vec<LapReport>> {
        check_batch(x, self.d(), "replace_batches")?;
        if ids.is_empty() || x.nrows() < ids.len() {
            return Err(Error::input(format!(
                "replace_batches: {} points cannot fill {} batches",
                x.nrows(),
                ids.len()
            )));
        }
        if let Some(b) = ids.iter().find(|&&b| b >= self.batches.len()) {
            return Err(Error::input(format!(
                "no batch {b} (there are {})",
                self.batches.len()
            )));
        }
        let model = self.require_model()?.clone();
        let (n, m) = (x.nrows(), ids.len());
        for (i, &b) in ids.iter().enumerate() {
            let part = x.slice(s![i * n / m..(i + 1) * n / m, ..]).to_owned();
            let (resp, ss) = model.summarize(part.view())?;
            self.batches[b] = Batch { x: part, resp, ss };
        }
        self.round = ids.to_vec();
        self.trace.clear();
        self.global_from_batches()?;
        self.run_laps()
    }

    /// A versioned snapshot of the current knowledge space (None before any data).
    pub fn snapshot(&self) -> Option<crate::snapshot::KnowledgeSnapshot> {
        self.model.as_ref().map(|m| {
            crate::snapshot::KnowledgeSnapshot::from_dpmm(
                m,
                &self.total.n.to_vec(),
                self.version,
                self.elbo,
            )
            .with_identity(self.ids.clone(), self.slot_of.clone())
        })
    }

    // ----- States for moves -----

    pub(crate) fn current_state(&self) -> Result<State> {
        let model = self.require_model()?.clone();
        let elbo = self.elbo.ok_or_else(|| Error::input("no data"))?;
        Ok(State {
            resp: self.batches.iter().map(|b| b.resp.clone()).collect(),
            ss: self.batches.iter().map(|b| b.ss.clone()).collect(),
            total: self.total.clone(),
            model,
            elbo,
        })
    }

    /// The exact state of given responsibilities: summaries, global step, ELBO.
    pub(crate) fn state_from_resp(&self, resp: Vec<Array2<f64>>) -> Result<State> {
        let mut ss = Vec::with_capacity(resp.len());
        for (b, r) in self.batches.iter().zip(resp.iter()) {
            ss.push(Summary::from_resp(self.cfg.obs, b.x.view(), r.view())?);
        }
        self.state_from_summaries(resp, ss)
    }

    /// `iters` VB sweeps over the batches `touched` (every batch when None): a local step on
    /// each, the others keeping their responsibilities and summaries, then one global step on
    /// the whole summary. Every sweep is a block coordinate-ascent step, so the ELBO (of all
    /// the data) cannot fall; with `touched = None` these are full-data sweeps (bnpy's refinement).
    pub(crate) fn refine_in(
        &self,
        mut st: State,
        iters: usize,
        touched: Option<&[bool]>,
    ) -> Result<State> {
        for _ in 0..iters {
            let mut resp = Vec::with_capacity(self.batches.len());
            let mut ss = Vec::with_capacity(self.batches.len());
            let old = std::mem::take(&mut st.resp).into_iter().zip(st.ss);
            for ((b, batch), (r_old, s_old)) in self.batches.iter().enumerate().zip(old) {
                if touched.is_none_or(|t| t[b]) {
                    let r = st.model.local_step(batch.x.view())?;
                    ss.push(Summary::from_resp(self.cfg.obs, batch.x.view(), r.view())?);
                    resp.push(r);
                } else {
                    resp.push(r_old);
                    ss.push(s_old);
                }
            }
            st = self.state_from_summaries(resp, ss)?;
        }
        Ok(st)
    }

    /// The state of responsibilities `resp` whose batch summaries are `ss` (the global step
    /// and ELBO of their sum).
    pub(crate) fn state_from_summaries(
        &self,
        resp: Vec<Array2<f64>>,
        ss: Vec<Summary>,
    ) -> Result<State> {
        let k = resp.first().map_or(0, Array2::ncols);
        let total = sum_summaries(&ss, self.cfg.obs, k, self.d())?;
        let model = DpmmModel::global_step(&self.prior, self.cfg.gamma1, self.cfg.gamma0, &total)?;
        let elbo = model.elbo(&total)?;
        Ok(State {
            resp,
            ss,
            total,
            model,
            elbo,
        })
    }

    /// The batches a move on components `cols` must refine: those with a point whose
    /// responsibility for one of them exceeds [`TOUCH_RESP`] (None, every batch, when
    /// `cfg.refine` is [`RefineScope::All`]).
    pub(crate) fn touched(&self, cols: &[usize]) -> Option<Vec<bool>> {
        match self.cfg.refine {
            RefineScope::All => None,
            RefineScope::Touched => Some(
                self.batches
                    .iter()
                    .map(|b| {
                        b.resp
                            .outer_iter()
                            .any(|row| cols.iter().any(|&c| row[c] > TOUCH_RESP))
                    })
                    .collect(),
            ),
        }
    }

    pub(crate) fn adopt(&mut self, st: State) {
        for ((b, r), s) in self.batches.iter_mut().zip(st.resp).zip(st.ss) {
            b.resp = r;
            b.ss = s;
        }
        self.total = st.total;
        self.trace.push(st.elbo.total);
        self.model = Some(st.model);
        self.elbo = Some(st.elbo);
    }

    /// All points with their hard assignment under the memoized responsibilities.
    pub(crate) fn hard_labels(&self) -> Vec<Vec<usize>> {
        self.batches
            .iter()
            .map(|b| {
                b.resp
                    .outer_iter()
                    .map(|row| {
                        let mut best = (f64::NEG_INFINITY, 0usize);
                        for (k, &v) in row.iter().enumerate() {
                            if v > best.0 {
                                best = (v, k);
                            }
                        }
                        best.1
                    })
                    .collect()
            })
            .collect()
    }

    /// Responsibilities with `extra` zero columns appended.
    pub(crate) fn widen(r: &Array2<f64>, extra: usize) -> Array2<f64> {
        let (n, k) = r.dim();
        let mut out = Array2::zeros((n, k + extra));
        out.slice_mut(s![.., ..k]).assign(r);
        out
    }
}
