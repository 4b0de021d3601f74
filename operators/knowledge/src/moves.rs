//! Birth, merge, delete and reorder moves of memoVB (Hughes & Sudderth 2013, bnpy's
//! `MemoVBMovesAlg`). Every move builds a complete candidate state and is kept only if the
//! whole-data ELBO of that state is higher than the current one's; otherwise nothing changes
//! (apart from the current state's own VB refinement, which cannot lower the ELBO).
//! Every accepted move keeps the components' ids in step with their positions
//! ([`crate::slots`]): a birth's fresh components get new ids and the target's id stays with
//! the piece that explains the target's old data, a merge keeps the older of the two ids, a delete drops the victim's, a reorder permutes them.

use ndarray::{Array2, Axis};

use crate::dp::l_alloc_of_counts;
use crate::error::Result;
use crate::kmeans::{enforce_min_size, kmeans};
use crate::memo::{MemoVb, State};
use crate::summary::Summary;

/// A refined current state and the batches it was refined over (None: all).
type Refined = (Option<Vec<bool>>, State);
use crate::obs::{comp_cumulant, comp_posterior};

/// Components a lap tries to split by a birth.
const MAX_BIRTH_TARGETS: usize = 4;
/// Components a lap tries to delete.
const MAX_DELETES: usize = 4;
/// Exact evaluations per merge round (pairs ranked by an upper bound on their gain).
const MAX_MERGE_EVALS: usize = 25;
/// Lloyd iterations of a birth proposal.
const KMEANS_ITERS: usize = 15;

impl MemoVb {
    /// The moves after a lap: birth, merge, delete, then reorder by size. Returns accepted moves.
    pub(crate) fn run_moves(&mut self) -> Result<Vec<String>> {
        let mut log = Vec::new();
        self.birth_moves(&mut log)?;
        self.merge_moves(&mut log)?;
        self.delete_moves(&mut log)?;
        self.reorder_by_size(&mut log)?;
        Ok(log)
    }

    /// Birth: split a target component's hard-assigned points by k-means++ into fresh
    /// components of at least the birth threshold each, refine, keep if the ELBO rises.
    /// A target whose birth failed is not retried until its count changes by more than
    /// `cfg.birth_retry_change` (relative).
    pub(crate) fn birth_moves(&mut self, log: &mut Vec<String>) -> Result<()> {
        let thr = self.cfg.effective_birth_threshold();
        let counts = self.total.n.to_vec();
        let tol = self.cfg.birth_retry_change;
        let failed = |n: f64, f: &[f64]| f.iter().any(|&v| (v - n).abs() <= tol * n.max(1.0));
        let mut targets: Vec<usize> = (0..counts.len())
            .filter(|&k| counts[k] >= 2.0 * thr as f64 && !failed(counts[k], &self.birth_failed))
            .collect();
        targets.sort_by(|&a, &b| counts[b].total_cmp(&counts[a]));
        targets.truncate(MAX_BIRTH_TARGETS);
        // The current state refined as long as a proposal would be: the fair comparison. Kept
        // while proposals are refused (the state does not change meanwhile).
        let mut cur_ref: Option<Refined> = None;
        let mut accepted_any = false;
        for target in targets {
            // Indices shift only through accepted births, which append: targets stay valid.
            let target_n = self.total.n[target];
            let labels = self.hard_labels();
            let mut members: Vec<(usize, usize)> = Vec::new();
            for (b, lb) in labels.iter().enumerate() {
                for (i, &l) in lb.iter().enumerate() {
                    if l == target {
                        members.push((b, i));
                    }
                }
            }
            if members.len() < 2 * thr {
                continue;
            }
            let d = self.d();
            let mut pts = Array2::zeros((members.len(), d));
            for (r, &(b, i)) in members.iter().enumerate() {
                pts.row_mut(r).assign(&self.batches[b].x.row(i));
            }
            let kmax = self.cfg.birth_max_fresh.min(members.len() / thr);
            // A wide split first (fast from K = 1); if refused, a binary split (finds the
            // two clusters a component still covers without paying for many fresh ones).
            let mut tries = vec![kmax];
            if kmax > 2 {
                tries.push(2);
            }
            let mut born = false;
            for kfresh in tries {
                if self.try_birth(target, &members, &pts, kfresh, thr, &mut cur_ref, log)? {
                    born = true;
                    accepted_any = true;
                    cur_ref = None;
                    break;
                }
            }
            if !born {
                self.birth_failed.push(target_n);
            }
        }
        if let (false, Some((_, st))) = (accepted_any, cur_ref) {
            self.adopt(st);
        }
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn try_birth(
        &mut self,
        target: usize,
        members: &[(usize, usize)],
        pts: &Array2<f64>,
        kfresh: usize,
        thr: usize,
        cur_ref: &mut Option<Refined>,
        log: &mut Vec<String>,
    ) -> Result<bool> {
        let (lab, centres) = kmeans(pts.view(), kfresh, KMEANS_ITERS, &mut self.rng);
        let Some((lab, kept)) = enforce_min_size(pts.view(), &lab, &centres, thr) else {
            return Ok(false);
        };
        let k = self.k();
        let extra = kept - 1;
        let mut resp: Vec<Array2<f64>> = self
            .batches
            .iter()
            .map(|b| Self::widen(&b.resp, extra))
            .collect();
        for (&(b, i), &c) in members.iter().zip(lab.iter()) {
            let col = if c == 0 { target } else { k + c - 1 };
            let mut row = resp[b].row_mut(i);
            row.fill(0.0);
            row[col] = 1.0;
        }
        let iters = self.cfg.refine_iters.max(1);
        // The batches the split changes (every batch under `RefineScope::All`): the others
        // keep their responsibilities, the fresh components' columns zero.
        let touched = self.touched(&[target]);
        let ss: Vec<Summary> = self
            .batches
            .iter()
            .zip(&resp)
            .enumerate()
            .map(|(b, (bt, r))| match &touched {
                Some(t) if !t[b] => Ok(bt.ss.with_extra(extra)),
                _ => Summary::from_resp(self.cfg.obs, bt.x.view(), r.view()),
            })
            .collect::<Result<_>>()?;
        let start = self.state_from_summaries(resp, ss)?;
        let cand = self.refine_in(start, iters, touched.as_deref())?;
        // The current state refined over the same batches: computed once while they stay.
        if cur_ref.as_ref().is_none_or(|c| c.0 != touched) {
            let st = self.refine_in(self.current_state()?, iters, touched.as_deref())?;
            *cur_ref = Some((touched, st));
        }
        let cur_total = cur_ref.as_ref().map_or(f64::INFINITY, |c| c.1.elbo.total);
        if cand.elbo.total > cur_total {
            log.push(format!(
                "birth {target}: +{extra} (K {k} -> {})",
                cand.model.k()
            ));
            self.adopt(cand);
            // The fresh components get new ids; the target's id goes to the piece that goes on
            // explaining the target's old data (most members outside this round's batches,
            // then most members), wherever the split put it.
            let fresh = self.fresh_ids(extra);
            self.ids.extend(fresh);
            let mut score = vec![(0usize, 0usize); kept];
            for (&(b, _), &c) in members.iter().zip(lab.iter()) {
                score[c].0 += usize::from(!self.round.contains(&b));
                score[c].1 += 1;
            }
            let heir = (0..kept)
                .max_by_key(|&c| (score[c], std::cmp::Reverse(c)))
                .unwrap_or(0);
            if heir != 0 {
                self.ids.swap(target, k + heir - 1);
            }
            Ok(true)
        } else {
            Ok(false)
        }
    }

    /// Merge: pairs ranked by an upper bound on the merged ELBO (exact data and allocation
    /// terms, entropy of the pair summed, which can only overestimate); the best pairs are
    /// evaluated exactly with the merged responsibilities, the first that raises the ELBO is kept;
    /// repeated until no pair does.
    pub(crate) fn merge_moves(&mut self, log: &mut Vec<String>) -> Result<()> {
        loop {
            let (Some(model), Some(cur)) = (self.model.as_ref(), self.elbo) else {
                return Ok(());
            };
            let k = model.k();
            if k < 2 {
                return Ok(());
            }
            let c0 = self.prior.cumulant()?;
            let counts = self.total.n.to_vec();
            let mut cands: Vec<(f64, usize, usize, f64)> = Vec::new();
            for a in 0..k {
                for b in (a + 1)..k {
                    let sx = &self.total.x.row(a) + &self.total.x.row(b);
                    let sxx = &self.total.xx.row(a) + &self.total.xx.row(b);
                    let p =
                        comp_posterior(&self.prior, counts[a] + counts[b], sx.view(), sxx.view());
                    let cab = comp_cumulant(&self.prior, &p)?;
                    let data = cur.data + model.obs.cumulant[a] + model.obs.cumulant[b] - c0 - cab;
                    let mut merged: Vec<f64> = counts.clone();
                    merged[a] += merged[b];
                    merged.remove(b);
                    let alloc = l_alloc_of_counts(&merged, self.cfg.gamma1, self.cfg.gamma0);
                    let bound = data + alloc + cur.entropy;
                    if bound > cur.total {
                        cands.push((bound, a, b, data + alloc));
                    }
                }
            }
            if cands.is_empty() {
                return Ok(());
            }
            cands.sort_by(|x, y| y.0.total_cmp(&x.0));
            let mut accepted = None;
            for &(_, a, b, data_alloc) in cands.iter().take(MAX_MERGE_EVALS) {
                let mut h_ab = 0.0;
                for bt in &self.batches {
                    for row in bt.resp.outer_iter() {
                        let r = row[a] + row[b];
                        if r > 0.0 {
                            h_ab -= r * r.ln();
                        }
                    }
                }
                let entropy = cur.entropy - self.total.entropy[a] - self.total.entropy[b] + h_ab;
                if data_alloc + entropy > cur.total {
                    accepted = Some((a, b));
                    break;
                }
            }
            let Some((a, b)) = accepted else {
                return Ok(());
            };
            let resp: Vec<Array2<f64>> = self
                .batches
                .iter()
                .map(|bt| {
                    let mut r = bt.resp.clone();
                    let col_b = r.column(b).to_owned();
                    let mut col_a = r.column_mut(a);
                    col_a += &col_b;
                    let keep: Vec<usize> = (0..k).filter(|&j| j != b).collect();
                    r.select(Axis(1), &keep)
                })
                .collect();
            let st = self.state_from_resp(resp)?;
            // The screen is exact up to rounding; the state's own ELBO is the judge.
            if st.elbo.total > cur.total {
                log.push(format!("merge {a}<-{b} (K {k} -> {})", k - 1));
                // The merged component keeps the older id (ids are handed out in order): pieces
                // of a split folded back give the component its id again.
                self.adopt(st);
                self.ids[a] = self.ids[a].min(self.ids[b]);
                self.ids.remove(b);
            } else {
                return Ok(());
            }
        }
    }

    /// Delete: a component smaller than the birth threshold is removed and its mass handed to
    /// the others (renormalised responsibilities, then refinement); kept if the ELBO rises.
    pub(crate) fn delete_moves(&mut self, log: &mut Vec<String>) -> Result<()> {
        let thr = self.cfg.effective_birth_threshold() as f64;
        for _ in 0..MAX_DELETES {
            let k = self.k();
            if k < 2 {
                return Ok(());
            }
            let counts = self.total.n.to_vec();
            let Some(victim) = (0..k)
                .filter(|&j| counts[j] < thr)
                .min_by(|&a, &b| counts[a].total_cmp(&counts[b]))
            else {
                return Ok(());
            };
            let keep: Vec<usize> = (0..k).filter(|&j| j != victim).collect();
            let touched = self.touched(&[victim]);
            let resp: Vec<Array2<f64>> = self
                .batches
                .iter()
                .map(|bt| {
                    let mut r = bt.resp.select(Axis(1), &keep);
                    for mut row in r.outer_iter_mut() {
                        let s: f64 = row.sum();
                        if s > 0.0 {
                            row.mapv_inplace(|v| v / s);
                        } else {
                            row.fill(1.0 / keep.len() as f64);
                        }
                    }
                    r
                })
                .collect();
            let iters = self.cfg.refine_iters.max(1);
            let cand = self.refine_in(self.state_from_resp(resp)?, iters, touched.as_deref())?;
            let cur = self.refine_in(self.current_state()?, iters, touched.as_deref())?;
            if cand.elbo.total > cur.elbo.total {
                log.push(format!(
                    "delete {victim} (N = {:.2}, K {k} -> {})",
                    counts[victim],
                    k - 1
                ));
                self.adopt(cand);
                self.ids.remove(victim);
            } else {
                self.adopt(cur);
                return Ok(());
            }
        }
        Ok(())
    }

    /// Reorders components by decreasing size (the stick-breaking prior favours it), kept when
    /// the ELBO does not fall (only the allocation term changes).
    pub(crate) fn reorder_by_size(&mut self, log: &mut Vec<String>) -> Result<()> {
        let (Some(cur), k) = (self.elbo, self.k()) else {
            return Ok(());
        };
        let counts = self.total.n.to_vec();
        let mut order: Vec<usize> = (0..k).collect();
        order.sort_by(|&a, &b| counts[b].total_cmp(&counts[a]));
        if order.iter().enumerate().all(|(i, &j)| i == j) {
            return Ok(());
        }
        let resp: Vec<Array2<f64>> = self
            .batches
            .iter()
            .map(|bt| bt.resp.select(Axis(1), &order))
            .collect();
        let st = self.state_from_resp(resp)?;
        if st.elbo.total >= cur.total {
            log.push("reorder by size".to_string());
            self.adopt(st);
            self.ids = order.iter().map(|&j| self.ids[j]).collect();
        }
        Ok(())
    }
}
