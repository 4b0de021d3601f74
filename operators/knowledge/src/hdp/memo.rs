//! memoVB for the HDP (bnpy's `MemoVBMovesAlg` with `HDPTopicModel`): one batch per group,
//! each batch's summary memoized, `SS = SS - SS_old[b] + SS_new[b]` after each batch's local
//! step and a global step after every batch; merges planned at the start of a lap (bnpy's
//! `selectCandidateMergePairs`, `total_size` ranking, at most 5 pairs per topic, pairs that
//! failed left out until their smaller count moves by 1% or 5 laps pass) and judged at its end
//! (`runMoves_Merge`: accepted when the whole-data ELBO does not drop by more than 1e-6 per
//! N*D); empty topics (`N_k < 0.001`) pruned at the end of a lap (bnpy's shuffle prune; the
//! order is kept, so a topic keeps its index and slot).
//!
//! Groups arrive (or are replaced) through [`HdpMemo::set_groups`]: a new group's batch is
//! added (a replaced one's old summary subtracted first); the topics it may need are proposed
//! by a DP mixture (memoVB with moves, HDP birth threshold) fitted to its latents alone, and
//! appended as new topics (bnpy's HDP birth fails at commit ffc2242, so this takes its place);
//! laps then run over all batches until the counts settle, and merges fold proposals that
//! duplicate existing topics back into them. Nothing is refitted from scratch.

use std::collections::HashMap;

use ndarray::{Array1, Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};

use crate::config::{KnowledgeConfig, ModelKind};
use crate::error::{Error, Result};
use crate::hdp::local::{GroupLocal, HDP_RESP_FLOOR, from_resp, local_step};
use crate::hdp::sticks::{
    SticksInput, l_alloc, make_initomega, make_initrho, optimize_rho, rho_to_beta,
};
use crate::hdp::summary::{HdpSummary, MergeTerms};
use crate::memo::MemoVb;
use crate::obs::{ObsPosterior, Prior};
use crate::vb::{ElboTerms, IterRecord, check_batch};

/// Most local-step iterations per group (bnpy's `nCoordAscentItersLP`).
pub const LOCAL_ITERS: usize = 100;
/// Convergence threshold of the local step on the doc-topic counts (bnpy's `convThrLP`).
pub const LOCAL_THR: f64 = 1e-3;
/// A merge is accepted unless the ELBO per N*D drops by more than this (bnpy's
/// `ELBO_GAP_ACCEPT_TOL`).
pub const ELBO_GAP_ACCEPT_TOL: f64 = 1e-6;
/// Most merge pairs one topic takes part in per lap (bnpy's `m_maxNumPairsContainingComp`).
pub const MAX_PAIRS_PER_TOPIC: usize = 5;
/// Topics with fewer expected points are pruned at the end of a lap (bnpy's shuffle prune).
pub const PRUNE_BELOW: f64 = 1e-3;

/// The ELBO's terms as bnpy's `calcELBO(todict=1)` and the observation model report them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HdpElbo {
    /// `L_alloc`: the top-level sticks and `nDoc K log alpha` (bnpy's `Lalloc`).
    pub alloc: f64,
    /// `Lslack`: `sum_d sum_k (N_dk - theta_dk + alpha E[beta_k]) E[log pi_dk]` (+ rem).
    pub slack: f64,
    /// `LcDtheta`: `-sum_d c_Dir(theta_d)`.
    pub c_d_theta: f64,
    /// `Lentropy`: `-sum r log r`.
    pub entropy: f64,
    /// `Ldata`.
    pub data: f64,
    /// The sum.
    pub total: f64,
}

/// The global parameters: topic posteriors and the top-level sticks.
#[derive(Clone, Debug, PartialEq)]
pub struct HdpGlobal {
    /// Topic posteriors.
    pub obs: ObsPosterior,
    /// `rho` (point estimate), length K.
    pub rho: Vec<f64>,
    /// `omega` (bnpy's `make_initomega`), length K.
    pub omega: Vec<f64>,
    /// Max |gradient| of the sticks objective at `rho` (in `logit(rho)`).
    pub grad_inf: f64,
}

impl HdpGlobal {
    /// `E[beta]` of the active topics and the leftover mass.
    pub fn beta(&self) -> (Vec<f64>, f64) {
        rho_to_beta(&self.rho)
    }
}

/// One group: its latents, local parameters and summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HdpBatch {
    /// The group's latents, N_d x D.
    pub x: Array2<f64>,
    /// Its latest local parameters.
    pub local: GroupLocal,
    /// Their summary, as added to the whole-data summary.
    pub summary: HdpSummary,
}

/// What a merge round did.
#[derive(Clone, Debug, PartialEq)]
pub struct MergeRecord {
    /// Planned pairs (topic uids).
    pub pairs: Vec<(u64, u64)>,
    /// For each pair tried: (pair, proposed ELBO total, accepted).
    pub trials: Vec<((u64, u64), f64, bool)>,
}

/// The HDP memoVB engine.
#[derive(Clone, Debug)]
pub struct HdpMemo {
    cfg: KnowledgeConfig,
    prior: Prior,
    batches: Vec<HdpBatch>,
    total: Option<HdpSummary>,
    global: Option<HdpGlobal>,
    uids: Vec<u64>,
    next_uid: u64,
    /// Failed merge pairs: (lap tried, smaller count then).
    failed: HashMap<(u64, u64), (usize, f64)>,
    laps_done: usize,
    history: Vec<IterRecord>,
}

impl HdpMemo {
    /// An engine without data for latents of dimension `d`.
    pub fn new(cfg: KnowledgeConfig, d: usize) -> Result<Self> {
        cfg.validate()?;
        if d == 0 {
            return Err(Error::input("hdp: latent dimension 0"));
        }
        let prior = Prior::new(cfg.obs, d, cfg.sf, cfg.kappa0);
        Ok(Self {
            cfg,
            prior,
            batches: Vec::new(),
            total: None,
            global: None,
            uids: Vec::new(),
            next_uid: 0,
            failed: HashMap::new(),
            laps_done: 0,
            history: Vec::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &KnowledgeConfig {
        &self.cfg
    }

    /// The topic prior.
    pub fn prior(&self) -> &Prior {
        &self.prior
    }

    /// The groups, in order.
    pub fn batches(&self) -> &[HdpBatch] {
        &self.batches
    }

    /// The whole-data summary (None before data).
    pub fn total(&self) -> Option<&HdpSummary> {
        self.total.as_ref()
    }

    /// The global parameters (None before data).
    pub fn global(&self) -> Option<&HdpGlobal> {
        self.global.as_ref()
    }

    /// Topic uids (stable across merges and prunes), length K.
    pub fn uids(&self) -> &[u64] {
        &self.uids
    }

    /// Number of topics.
    pub fn k(&self) -> usize {
        self.uids.len()
    }

    /// Per-lap history.
    pub fn history(&self) -> &[IterRecord] {
        &self.history
    }

    /// Starts from given responsibilities, one matrix per group (bnpy's `initLPFromResp`,
    /// summary, global step); replaces everything the engine held.
    pub fn init_from_resp(&mut self, groups: Vec<(Array2<f64>, Array2<f64>)>) -> Result<()> {
        let k = groups.first().map_or(0, |(_, r)| r.ncols());
        if k == 0 {
            return Err(Error::input("hdp init: no groups or no topics"));
        }
        self.batches.clear();
        self.total = None;
        self.global = None;
        self.failed.clear();
        self.uids = (0..k as u64).collect();
        self.next_uid = k as u64;
        for (x, resp) in groups {
            check_batch(x.view(), self.prior.d, "hdp init")?;
            if resp.dim() != (x.nrows(), k) {
                return Err(Error::input(format!(
                    "hdp init: responsibilities {:?} for {} latents and K = {k}",
                    resp.dim(),
                    x.nrows()
                )));
            }
            let local = from_resp(resp, self.cfg.alpha);
            let summary = HdpSummary::of_group(self.cfg.obs, x.view(), &local)?;
            self.add_to_total(&summary)?;
            self.batches.push(HdpBatch { x, local, summary });
        }
        self.global_step()
    }

    fn add_to_total(&mut self, s: &HdpSummary) -> Result<()> {
        match &mut self.total {
            Some(t) => t.add_assign(s),
            None => {
                self.total = Some(s.clone());
                Ok(())
            }
        }
    }

    /// Global step from the whole-data summary: topic posteriors, then rho (warm-started from
    /// the previous rho when K is unchanged, as bnpy does) with omega at `make_initomega`.
    pub fn global_step(&mut self) -> Result<()> {
        let total = self
            .total
            .as_ref()
            .ok_or_else(|| Error::input("hdp: no data"))?;
        let obs = ObsPosterior::from_summary(&self.prior, &total.obs)?;
        let k = total.k();
        let (gamma, alpha) = (self.cfg.gamma0, self.cfg.alpha);
        let init = match &self.global {
            Some(g) if g.rho.len() == k => g.rho.clone(),
            _ => make_initrho(k, total.n_doc, gamma),
        };
        let omega = make_initomega(k, total.n_doc, gamma);
        let mut rem_vec = vec![0.0; k];
        if let Some(last) = rem_vec.last_mut() {
            *last = total.sum_log_pi_rem;
        }
        let sum_log_pi = total.sum_log_pi.to_vec();
        let inp = SticksInput {
            sum_log_pi: &sum_log_pi,
            sum_log_pi_rem_vec: &rem_vec,
            n_doc: total.n_doc,
            gamma,
            alpha,
        };
        let (rho, _, grad_inf) = optimize_rho(&init, &omega, &inp);
        self.global = Some(HdpGlobal {
            obs,
            rho,
            omega,
            grad_inf,
        });
        Ok(())
    }

    /// The ELBO of the current global parameters and whole-data summary.
    pub fn elbo(&self) -> Result<HdpElbo> {
        let (Some(t), Some(g)) = (&self.total, &self.global) else {
            return Err(Error::input("hdp: no data"));
        };
        elbo_of(&self.cfg, &self.prior, t, g)
    }

    /// The local step of latents `x` under the current global parameters.
    pub fn local(&self, x: ArrayView2<f64>) -> Result<GroupLocal> {
        let g = self
            .global
            .as_ref()
            .ok_or_else(|| Error::input("hdp: no model yet"))?;
        check_batch(x, self.prior.d, "hdp local step")?;
        let (beta, rem) = g.beta();
        let ab: Vec<f64> = beta.iter().map(|b| self.cfg.alpha * b).collect();
        Ok(local_step(
            g.obs.log_lik(x).view(),
            &ab,
            self.cfg.alpha * rem,
            LOCAL_ITERS,
            LOCAL_THR,
        ))
    }

    /// Visits batch `b`: local step, `SS - SS_old[b] + SS_new[b]`, global step.
    pub fn visit(&mut self, b: usize) -> Result<()> {
        let local = self.local(self.batches[b].x.view())?;
        let summary = HdpSummary::of_group(self.cfg.obs, self.batches[b].x.view(), &local)?;
        let total = self
            .total
            .as_mut()
            .ok_or_else(|| Error::input("hdp: no data"))?;
        total.sub_assign(&self.batches[b].summary)?;
        total.add_assign(&summary)?;
        self.batches[b].local = local;
        self.batches[b].summary = summary;
        self.global_step()
    }

    /// A full pass (bnpy's `doFullPassBeforeMstep`): every batch's local step under the
    /// current global parameters, the whole-data summary rebuilt as their sum (no
    /// subtraction residue), then one global step.
    pub fn full_pass(&mut self) -> Result<()> {
        let mut total: Option<HdpSummary> = None;
        for b in 0..self.batches.len() {
            let local = self.local(self.batches[b].x.view())?;
            let summary = HdpSummary::of_group(self.cfg.obs, self.batches[b].x.view(), &local)?;
            match &mut total {
                Some(t) => t.add_assign(&summary)?,
                None => total = Some(summary.clone()),
            }
            self.batches[b].local = local;
            self.batches[b].summary = summary;
        }
        if total.is_some() {
            self.total = total;
        }
        self.global_step()
    }

    /// Plans merge pairs from the current counts (bnpy's `selectCandidateMergePairs`).
    pub fn plan_merges(&self) -> Vec<(usize, usize)> {
        let Some(t) = &self.total else {
            return Vec::new();
        };
        let n = &t.obs.n;
        let k = n.len();
        let mut eligible = Vec::new();
        for a in 0..k {
            for b in a + 1..k {
                let key = (self.uids[a], self.uids[b]);
                if let Some(&(lap, min_count)) = self.failed.get(&key) {
                    let now = n[a].min(n[b]);
                    let perc = (min_count - now).abs() / min_count.max(1e-300);
                    if self.laps_done.saturating_sub(lap) < 5 && perc < 0.01 {
                        continue;
                    }
                }
                eligible.push((a, b, n[a] + n[b]));
            }
        }
        // np.argsort(-score) on these small arrays is stable: ties keep (a, b) order.
        eligible.sort_by(|x, y| y.2.total_cmp(&x.2));
        let mut usage = vec![0usize; k];
        let mut out = Vec::new();
        for (a, b, _) in eligible {
            if usage[a] >= MAX_PAIRS_PER_TOPIC || usage[b] >= MAX_PAIRS_PER_TOPIC {
                continue;
            }
            usage[a] += 1;
            usage[b] += 1;
            out.push((a, b));
        }
        out
    }

    /// Tries the planned pairs in order (bnpy's `runMoves_Merge`); accepted merges are
    /// applied to the whole-data summary, every batch's summary and local parameters.
    pub fn run_merges(&mut self, pairs: &[(usize, usize)]) -> Result<MergeRecord> {
        let pair_uids: Vec<(u64, u64)> = pairs
            .iter()
            .map(|&(a, b)| (self.uids[a], self.uids[b]))
            .collect();
        let mut record = MergeRecord {
            pairs: pair_uids.clone(),
            trials: Vec::new(),
        };
        let (Some(_), Some(_)) = (&self.total, &self.global) else {
            return Ok(record);
        };
        let d = self.prior.d as f64;
        let scale = |t: &HdpSummary| t.obs.total() * d;
        let mut loss = {
            let t = self
                .total
                .as_ref()
                .ok_or_else(|| Error::input("hdp: no data"))?;
            -self.elbo()?.total / scale(t)
        };
        let mut touched: Vec<u64> = Vec::new();
        for &(ua, ub) in &pair_uids {
            if touched.contains(&ua) || touched.contains(&ub) {
                continue;
            }
            let (Some(a), Some(b)) = (
                self.uids.iter().position(|&u| u == ua),
                self.uids.iter().position(|&u| u == ub),
            ) else {
                continue;
            };
            let m = self.batches.iter().fold(MergeTerms::zero(), |acc, bt| {
                acc.plus(MergeTerms::of_group(&bt.local, a, b))
            });
            let total = self
                .total
                .as_ref()
                .ok_or_else(|| Error::input("hdp: no data"))?;
            let prop_total = total.merged(a, b, &m);
            let mut prop = self.clone();
            prop.total = Some(prop_total);
            prop.global = None; // K changed: bnpy's default initrho
            prop.global_step()?;
            let prop_elbo = prop.elbo()?.total;
            let prop_loss = -prop_elbo / scale(prop.total.as_ref().unwrap_or(total));
            let ok = prop_loss < loss + ELBO_GAP_ACCEPT_TOL;
            record.trials.push(((ua, ub), prop_elbo, ok));
            if ok {
                touched.extend([ua, ub]);
                for bt in &mut prop.batches {
                    let mb = MergeTerms::of_group(&bt.local, a, b);
                    bt.summary = bt.summary.merged(a, b, &mb);
                    bt.local = bt.local.merged(a, b);
                }
                prop.uids.remove(b);
                *self = prop;
                loss = prop_loss;
            } else {
                let t = self
                    .total
                    .as_ref()
                    .ok_or_else(|| Error::input("hdp: no data"))?;
                self.failed
                    .insert((ua, ub), (self.laps_done, t.obs.n[a].min(t.obs.n[b])));
            }
        }
        Ok(record)
    }

    /// Removes topics with fewer than [`PRUNE_BELOW`] expected points (bnpy's shuffle prune),
    /// keeping the order; the global step follows when anything went.
    pub fn prune(&mut self) -> Result<bool> {
        let Some(t) = &self.total else {
            return Ok(false);
        };
        let keep: Vec<usize> = (0..t.k()).filter(|&k| t.obs.n[k] >= PRUNE_BELOW).collect();
        if keep.len() == t.k() || keep.is_empty() {
            return Ok(false);
        }
        self.total = Some(t.select(&keep));
        for bt in &mut self.batches {
            bt.summary = bt.summary.select(&keep);
            bt.local = bt.local.select(&keep);
        }
        self.uids = keep.iter().map(|&k| self.uids[k]).collect();
        self.global = None;
        self.global_step()?;
        Ok(true)
    }

    /// One lap: plan merges (when `merges`), visit every batch (or one full pass), judge the
    /// merges, prune.
    pub fn lap(&mut self, merges: bool, full_pass: bool) -> Result<Option<MergeRecord>> {
        let plan = if merges && self.cfg.moves {
            Some(self.plan_merges())
        } else {
            None
        };
        if full_pass {
            self.full_pass()?;
        } else {
            for b in 0..self.batches.len() {
                self.visit(b)?;
            }
        }
        let record = match plan {
            Some(p) if !p.is_empty() => Some(self.run_merges(&p)?),
            _ => None,
        };
        self.prune()?;
        self.laps_done += 1;
        let elbo = self.elbo()?;
        let t = self
            .total
            .as_ref()
            .ok_or_else(|| Error::input("hdp: no data"))?;
        self.history.push(IterRecord {
            iter: self.laps_done,
            k: t.k(),
            n_k: t.obs.n.to_vec(),
            elbo: ElboTerms {
                data: elbo.data,
                alloc: elbo.alloc + elbo.slack + elbo.c_d_theta,
                entropy: elbo.entropy,
                total: elbo.total,
                normalized: elbo.total / (t.obs.total() * self.prior.d as f64),
            },
            moves: record
                .iter()
                .flat_map(|r| r.trials.iter())
                .filter(|t| t.2)
                .map(|t| format!("merge {} {}", t.0.0, t.0.1))
                .collect(),
        });
        Ok(record)
    }

    /// Laps until no count N_k and no rho_k moves by more than `count_tol` in a lap and no
    /// merge was accepted, at most `cfg.laps`; the first lap a full pass, merges from the
    /// second lap on (bnpy's `m_startLap`). bnpy stops on the counts alone; the sticks are
    /// checked too because `rho` and the groups' `E[log pi]` settle more slowly than the
    /// assignments once these are nearly hard.
    pub fn run_laps(&mut self) -> Result<usize> {
        let mut prev: Option<(Array1<f64>, Vec<f64>)> = None;
        for lap in 0..self.cfg.laps {
            let rec = self.lap(lap >= 1, lap == 0)?;
            let merged = rec.is_some_and(|r| r.trials.iter().any(|t| t.2));
            let n = self
                .total
                .as_ref()
                .map(|t| t.obs.n.clone())
                .ok_or_else(|| Error::input("hdp: no data"))?;
            let rho = self
                .global
                .as_ref()
                .map(|g| g.rho.clone())
                .unwrap_or_default();
            let tol = self.cfg.count_tol;
            let settled = prev.as_ref().is_some_and(|(p, r)| {
                p.len() == n.len()
                    && p.iter().zip(n.iter()).all(|(a, b)| (a - b).abs() <= tol)
                    && r.iter().zip(&rho).all(|(a, b)| (a - b).abs() <= tol)
            });
            if settled && !merged {
                return Ok(lap + 1);
            }
            prev = Some((n, rho));
        }
        Ok(self.cfg.laps)
    }

    /// Adds or replaces groups (`(position, latents)`; a position equal to the number of
    /// groups appends), proposes the new topics each needs, then runs laps.
    pub fn set_groups(&mut self, groups: Vec<(usize, Array2<f64>)>) -> Result<usize> {
        for (pos, x) in groups {
            self.set_group_no_laps(pos, x)?;
        }
        self.global_step()?;
        self.run_laps()
    }

    fn set_group_no_laps(&mut self, pos: usize, x: Array2<f64>) -> Result<()> {
        check_batch(x.view(), self.prior.d, "hdp group")?;
        if pos > self.batches.len() {
            return Err(Error::input(format!(
                "hdp: group position {pos} but only {} groups",
                self.batches.len()
            )));
        }
        // The group's own topics, proposed by a DP mixture on its latents.
        let proposal = propose_topics(&self.cfg, x.view())?;
        let fresh = proposal.ncols();
        let k_old = self.k();
        if let Some(t) = &mut self.total {
            *t = t.with_extra(fresh);
        }
        for bt in &mut self.batches {
            bt.summary = bt.summary.with_extra(fresh);
            bt.local = bt.local.with_extra(&vec![0.0; fresh]);
        }
        self.uids
            .extend((0..fresh as u64).map(|i| self.next_uid + i));
        self.next_uid += fresh as u64;
        let k = k_old + fresh;
        let mut resp = Array2::from_elem((x.nrows(), k), HDP_RESP_FLOOR);
        resp.slice_mut(ndarray::s![.., k_old..]).assign(&proposal);
        let local = from_resp(resp, self.cfg.alpha);
        let summary = HdpSummary::of_group(self.cfg.obs, x.view(), &local)?;
        if pos < self.batches.len() {
            let old = self.batches[pos].summary.clone();
            if let Some(t) = &mut self.total {
                t.sub_assign(&old)?;
            }
        }
        self.add_to_total(&summary)?;
        let batch = HdpBatch { x, local, summary };
        if pos < self.batches.len() {
            self.batches[pos] = batch;
        } else {
            self.batches.push(batch);
        }
        self.global = None;
        Ok(())
    }
}

/// Format tag of [`HdpMemoState`].
pub const HDP_STATE_FORMAT: &str = "stellar-hdp-memovb-state-v1";

/// Everything [`HdpMemo`] needs to continue exactly: the batches (latents, local parameters,
/// summaries), the whole-data summary, rho and omega (the topic posteriors are the global step
/// of the summary and are recomputed), topic uids and the merge bookkeeping.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HdpMemoState {
    /// [`HDP_STATE_FORMAT`].
    pub format: String,
    /// Latent dimension D.
    pub d: usize,
    /// The groups, in order.
    pub batches: Vec<HdpBatch>,
    /// The whole-data summary (None before data).
    pub total: Option<HdpSummary>,
    /// rho (empty before data).
    pub rho: Vec<f64>,
    /// omega (empty before data).
    pub omega: Vec<f64>,
    /// Topic uids.
    pub uids: Vec<u64>,
    /// The next uid to hand out.
    pub next_uid: u64,
    /// Failed merge pairs: ((uid, uid), (lap, smaller count)).
    pub failed: Vec<((u64, u64), (usize, f64))>,
    /// Laps so far.
    pub laps_done: usize,
    /// Per-lap history.
    pub history: Vec<IterRecord>,
}

impl HdpMemo {
    /// The complete state (a copy).
    pub fn to_state(&self) -> HdpMemoState {
        let mut failed: Vec<_> = self.failed.iter().map(|(k, v)| (*k, *v)).collect();
        failed.sort_by_key(|a| a.0);
        HdpMemoState {
            format: HDP_STATE_FORMAT.to_string(),
            d: self.prior.d,
            batches: self.batches.clone(),
            total: self.total.clone(),
            rho: self
                .global
                .as_ref()
                .map(|g| g.rho.clone())
                .unwrap_or_default(),
            omega: self
                .global
                .as_ref()
                .map(|g| g.omega.clone())
                .unwrap_or_default(),
            uids: self.uids.clone(),
            next_uid: self.next_uid,
            failed,
            laps_done: self.laps_done,
            history: self.history.clone(),
        }
    }

    /// Rebuilds an engine from [`HdpMemo::to_state`] under `cfg`; checks the shapes.
    pub fn from_state(cfg: KnowledgeConfig, state: HdpMemoState) -> Result<Self> {
        let bad = |what: String| Error::input(format!("hdp state: {what}"));
        if state.format != HDP_STATE_FORMAT {
            return Err(bad(format!(
                "field `format` is `{}`, expected `{HDP_STATE_FORMAT}`",
                state.format
            )));
        }
        let mut memo = Self::new(cfg, state.d)?;
        let k = state.uids.len();
        for (j, b) in state.batches.iter().enumerate() {
            if b.x.ncols() != state.d || b.summary.k() != k || b.local.theta.len() != k {
                return Err(bad(format!(
                    "field `batches[{j}]` does not have D = {} and K = {k}",
                    state.d
                )));
            }
        }
        if let Some(t) = &state.total {
            if t.k() != k || state.rho.len() != k || state.omega.len() != k {
                return Err(bad(format!(
                    "fields `total`, `rho`, `omega` do not have K = {k}"
                )));
            }
            memo.global = Some(HdpGlobal {
                obs: ObsPosterior::from_summary(&memo.prior, &t.obs)?,
                rho: state.rho.clone(),
                omega: state.omega.clone(),
                grad_inf: f64::NAN,
            });
        }
        memo.batches = state.batches;
        memo.total = state.total;
        memo.uids = state.uids;
        memo.next_uid = state.next_uid;
        memo.failed = state.failed.into_iter().collect();
        memo.laps_done = state.laps_done;
        memo.history = state.history;
        Ok(memo)
    }
}

/// The ELBO (bnpy's `calcELBO` from a summary, plus the observation model's `Ldata`).
pub fn elbo_of(
    cfg: &KnowledgeConfig,
    prior: &Prior,
    t: &HdpSummary,
    g: &HdpGlobal,
) -> Result<HdpElbo> {
    let alpha = cfg.alpha;
    let alloc = l_alloc(&g.rho, &g.omega, t.n_doc, alpha, cfg.gamma0);
    let (beta, _) = g.beta();
    let mut cum = 0.0;
    let mut slack_ab = 0.0;
    for (k, b) in beta.iter().enumerate() {
        slack_ab += alpha * b * t.sum_log_pi[k];
        cum += b;
    }
    // sumLogPiRemVec has its entry at K-1, weighted by Ebeta_gt[K-1] = 1 - sum(Ebeta).
    slack_ab += alpha * (1.0 - cum) * t.sum_log_pi_rem;
    let slack = t.slack_theta.sum() + t.slack_theta_rem + slack_ab;
    let c_d_theta = -(t.gammaln_sum_theta - t.gammaln_theta.sum() - t.gammaln_theta_rem);
    let entropy = t.obs.entropy.sum();
    let data = g.obs.elbo_data(prior, &t.obs)?;
    Ok(HdpElbo {
        alloc,
        slack,
        c_d_theta,
        entropy,
        data,
        total: alloc + slack + c_d_theta + entropy + data,
    })
}

/// Candidate topics for one group: responsibilities (N x K') of a DP mixture fitted to its
/// latents by memoVB with moves (the HDP's birth threshold).
fn propose_topics(cfg: &KnowledgeConfig, x: ArrayView2<f64>) -> Result<Array2<f64>> {
    let dcfg = KnowledgeConfig {
        model: ModelKind::Hdp,
        batches: cfg.batches.min(x.nrows()).max(1),
        ..cfg.clone()
    };
    let memo = MemoVb::fit(dcfg, x)?;
    let dp = memo
        .model()
        .ok_or_else(|| Error::input("hdp: no topics proposed"))?;
    let resp = dp.local_step(x)?;
    // Keep only proposals that explain something.
    let n = resp.sum_axis(Axis(0));
    let keep: Vec<usize> = (0..n.len()).filter(|&k| n[k] >= PRUNE_BELOW).collect();
    Ok(resp.select(Axis(1), &keep))
}
