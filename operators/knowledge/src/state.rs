//! memoVB's complete state as a serialisable value, so a checkpoint at a task boundary
//! continues the knowledge space exactly: every memoized batch (points, responsibilities,
//! summaries), the global summary, the ELBO history and the move bookkeeping, not only the
//! snapshot the policy reads.
//!
//! The model (component posteriors, sticks) is not stored: it is always the global step of the
//! global summary, so [`MemoVb::from_state`] recomputes it and checks that it reproduces the
//! stored ELBO bit for bit. The move RNG is not stored either (`StdRng` cannot be saved):
//! callers that need exact continuation re-seed it at each task start with [`MemoVb::reseed`].

use std::path::Path;

use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::config::KnowledgeConfig;
use crate::error::{Error, Result};
use crate::memo::{Batch, MemoVb, sum_summaries};
use crate::slots::ComponentSlots;
use crate::summary::Summary;
use crate::vb::{DpmmModel, ElboTerms, IterRecord};

/// Format tag of [`MemoVbState`].
pub const STATE_FORMAT: &str = "stellar-memovb-state-v2";

/// The format before components had ids and slots: still read (ids 0..K in position order;
/// slots assigned positionally, the meaning the policy's table rows had then).
pub const STATE_FORMAT_V1: &str = "stellar-memovb-state-v1";

/// Everything [`MemoVb`] needs to continue exactly (see the module docs for what is derived).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MemoVbState {
    /// [`STATE_FORMAT`].
    pub format: String,
    /// The engine's configuration.
    pub config: KnowledgeConfig,
    /// Latent dimension D.
    pub d: usize,
    /// The memoized batches, in order.
    pub batches: Vec<Batch>,
    /// The global summary (the sum of the batches' summaries).
    pub total: Summary,
    /// The whole-data ELBO of the current model (None before any data).
    pub elbo: Option<ElboTerms>,
    /// Per-lap history.
    pub history: Vec<IterRecord>,
    /// ELBO after every global step since data were last added.
    pub trace: Vec<f64>,
    /// Laps run so far.
    pub laps_done: usize,
    /// Snapshot version.
    pub version: u64,
    /// Counts of components whose birth was refused.
    pub birth_failed: Vec<f64>,
    /// Stable component ids in position order (absent in v1 states).
    #[serde(default)]
    pub ids: Vec<u64>,
    /// The next id to hand out.
    #[serde(default)]
    pub next_id: u64,
    /// The policy table's rows the components hold.
    #[serde(default)]
    pub slots: ComponentSlots,
    /// The batches of the current round (what `SweepScope::Round` laps visit).
    #[serde(default)]
    pub round: Vec<usize>,
}

fn state_err(reason: impl Into<String>) -> Error {
    Error::input(format!("memoVB state: {}", reason.into()))
}

impl MemoVb {
    /// The complete state (a copy).
    pub fn to_state(&self) -> MemoVbState {
        MemoVbState {
            format: STATE_FORMAT.to_string(),
            config: self.cfg.clone(),
            d: self.d(),
            batches: self.batches.clone(),
            total: self.total.clone(),
            elbo: self.elbo,
            history: self.history.clone(),
            trace: self.trace.clone(),
            laps_done: self.laps_done,
            version: self.version,
            birth_failed: self.birth_failed.clone(),
            ids: self.ids.clone(),
            next_id: self.next_id,
            slots: self.slots.clone(),
            round: self.round.clone(),
        }
    }

    /// Rebuilds an engine from [`MemoVb::to_state`]; checks shapes and that the recomputed
    /// model reproduces the stored ELBO. The move RNG starts from `config.seed`.
    pub fn from_state(state: MemoVbState) -> Result<Self> {
        let legacy = state.format == STATE_FORMAT_V1;
        if state.format != STATE_FORMAT && !legacy {
            return Err(state_err(format!(
                "field `format` is `{}`, expected `{STATE_FORMAT}` (or the older \
                 `{STATE_FORMAT_V1}`)",
                state.format
            )));
        }
        let mut m = Self::new(state.config, state.d)?;
        let d = state.d;
        let k = state.total.n.len();
        for (b, batch) in state.batches.iter().enumerate() {
            let n = batch.x.nrows();
            if batch.x.ncols() != d || batch.resp.dim() != (n, k) || batch.ss.n.len() != k {
                return Err(state_err(format!(
                    "batch {b}: x is {:?}, resp {:?}, summary K = {}; expected N x {d}, N x {k}, K = {k}",
                    batch.x.dim(),
                    batch.resp.dim(),
                    batch.ss.n.len()
                )));
            }
        }
        if state.batches.is_empty() != state.elbo.is_none() {
            return Err(state_err(
                "field `elbo` must be present exactly when there are batches",
            ));
        }
        let ss: Vec<Summary> = state.batches.iter().map(|b| b.ss.clone()).collect();
        let sum = sum_summaries(&ss, m.cfg.obs, k, d)?;
        if sum != state.total {
            return Err(state_err(
                "field `total` is not the sum of the batches' summaries",
            ));
        }
        if let Some(stored) = state.elbo {
            let model = DpmmModel::global_step(&m.prior, m.cfg.gamma1, m.cfg.gamma0, &state.total)?;
            let elbo = model.elbo(&state.total)?;
            if elbo != stored {
                return Err(state_err(format!(
                    "the model recomputed from `total` has ELBO {}, the state says {}",
                    elbo.total, stored.total
                )));
            }
            m.model = Some(model);
            m.elbo = Some(elbo);
        }
        m.batches = state.batches;
        m.total = state.total;
        m.history = state.history;
        m.trace = state.trace;
        m.laps_done = state.laps_done;
        m.version = state.version;
        m.birth_failed = state.birth_failed;
        if let Some(b) = state.round.iter().find(|&&b| b >= m.batches.len()) {
            return Err(state_err(format!(
                "field `round` names batch {b}, there are {}",
                m.batches.len()
            )));
        }
        m.round = state.round;
        if legacy {
            m.ids = (0..k as u64).collect();
            m.next_id = k as u64;
            m.slots = ComponentSlots::default();
            m.positional_slots = true;
            m.sync_slots();
        } else {
            let mut sorted = state.ids.clone();
            sorted.sort_unstable();
            sorted.dedup();
            if sorted.len() != k || sorted.last().is_some_and(|&l| l >= state.next_id) {
                return Err(state_err(format!(
                    "field `ids` must hold K = {k} distinct ids below `next_id` = {}, got {:?}",
                    state.next_id, state.ids
                )));
            }
            if state
                .slots
                .held
                .iter()
                .any(|(id, _)| !state.ids.contains(id))
            {
                return Err(state_err(
                    "field `slots` names a component that is not in `ids`",
                ));
            }
            m.slot_of = state
                .ids
                .iter()
                .map(|&id| state.slots.slot_of(id))
                .collect();
            m.ids = state.ids;
            m.next_id = state.next_id;
            m.slots = state.slots;
        }
        Ok(m)
    }

    /// Restarts the move RNG (birth proposals, data splits) from `seed`, so what follows
    /// depends only on the state and `seed`, not on draws made before a checkpoint.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = StdRng::seed_from_u64(seed);
    }

    /// Writes [`MemoVb::to_state`] as JSON (floats round-trip exactly).
    pub fn save_state(&self, path: &Path) -> Result<()> {
        let json = serde_json::to_vec(&self.to_state()).map_err(|e| Error::File {
            reason: format!("encoding the memoVB state: {e}"),
            path: path.to_path_buf(),
        })?;
        std::fs::write(path, json).map_err(|source| Error::Io {
            source,
            path: path.to_path_buf(),
        })
    }

    /// Reads a state written by [`MemoVb::save_state`]; errors name the file.
    pub fn load_state(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            source,
            path: path.to_path_buf(),
        })?;
        let state: MemoVbState = serde_json::from_slice(&bytes).map_err(|e| Error::File {
            reason: format!("not a memoVB state: {e}"),
            path: path.to_path_buf(),
        })?;
        Self::from_state(state).map_err(|e| Error::File {
            reason: e.to_string(),
            path: path.to_path_buf(),
        })
    }
}
