//! The knowledge snapshot the policy reads, computed from the exact (fixed-point) global
//! statistics: the differential collection's sum in the dataflow, the same integer sum
//! ([`exact_total`]) outside it, so both give the same bits.

use std::collections::BTreeMap;

use stellar_knowledge::{DpmmModel, KnowledgeConfig, KnowledgeSnapshot, MemoVb, Prior};

use crate::error::Result;
use crate::fixed::{StatKey, decode};
use crate::summarize::{slices_of, summarize_slice};

/// The fixed-point sum of every memoized batch's statistics of `memo`, slice by slice as the
/// `summarize` stage computes them (what the collection holds, on any number of workers).
pub fn exact_total(memo: &MemoVb) -> Result<BTreeMap<StatKey, i128>> {
    let mut total: BTreeMap<StatKey, i128> = BTreeMap::new();
    let obs = memo.config().obs;
    for (b, batch) in memo.batches().iter().enumerate() {
        for slice in slices_of(0, b as u64, obs, (batch.x.view(), batch.resp.view()), 0) {
            for (key, v) in summarize_slice(&slice)? {
                *total.entry(key).or_insert(0) += v;
            }
        }
    }
    total.retain(|_, v| *v != 0);
    Ok(total)
}

/// The versioned snapshot of the DP mixture whose global statistics are `total` (K at least
/// `k`): the global step (bnpy's) from the decoded summary, its ELBO, the counts (no ids or
/// slots: the caller adds memoVB's with [`KnowledgeSnapshot::with_identity`]).
pub fn snapshot_from_total(
    cfg: &KnowledgeConfig,
    d: usize,
    k: usize,
    version: u64,
    total: &BTreeMap<StatKey, i128>,
) -> Result<KnowledgeSnapshot> {
    let ss = decode(cfg.obs, d, k, total.iter());
    let prior = Prior::new(cfg.obs, d, cfg.sf, cfg.kappa0);
    let model = DpmmModel::global_step(&prior, cfg.gamma1, cfg.gamma0, &ss)?;
    let elbo = model.elbo(&ss)?;
    Ok(KnowledgeSnapshot::from_dpmm(
        &model,
        &ss.n.to_vec(),
        version,
        Some(elbo),
    ))
}

/// [`snapshot_from_total`] of [`exact_total`], with the components' ids and slots: the
/// snapshot the dataflow publishes for `memo`'s current state (None before any data).
pub fn exact_snapshot(memo: &MemoVb) -> Result<Option<KnowledgeSnapshot>> {
    if memo.model().is_none() {
        return Ok(None);
    }
    let total = exact_total(memo)?;
    Ok(Some(
        snapshot_from_total(memo.config(), memo.d(), memo.k(), memo.version(), &total)?
            .with_identity(
                memo.component_ids().to_vec(),
                memo.component_slots().to_vec(),
            ),
    ))
}
