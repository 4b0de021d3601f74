//! TS-Stellar's skill level of the knowledge space (paper Eq. hdp2, Algorithm 2 lines 8-11):
//! an HDP over the skill latents with one group per task. Every task keeps the skill latents of
//! its latest knowledge update, so old tasks' groups persist after their data are gone (as
//! memoVB batches persist for the task-level DP). Each update adds the task's group, or
//! replaces its batch (`SS - SS_old + SS_new`), and continues the HDP's memoVB from where it
//! stood ([`crate::hdp::HdpMemo`]): nothing is refitted from scratch. The maths is
//! [`crate::hdp`]; this keeps the task-to-group map, gives each task its mixture over the
//! shared skills, and infers the mixture of an unknown group from the latents it has seen
//! ([`SkillKnowledge::inferred_snapshot`]), which evaluation uses instead of the task index.

use std::path::Path;

use crate::config::{KnowledgeConfig, ModelKind};
use crate::error::{Error, Result};
use crate::hdp::memo::HdpMemoState;
use crate::hdp::{HdpMemo, HdpModel};
use crate::slots::ComponentSlots;
use crate::snapshot::KnowledgeSnapshot;
use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};

/// The skill-level HDP and the per-task skill latents it is fitted to.
#[derive(Debug, Clone)]
pub struct SkillKnowledge {
    cfg: KnowledgeConfig,
    /// (task index, its latest skill latents `n x D`), in the order tasks were first seen:
    /// the position is the task's HDP group.
    groups: Vec<(usize, Array2<f64>)>,
    memo: Option<HdpMemo>,
    model: Option<HdpModel>,
    training: Option<usize>,
    version: u64,
    /// The policy's skill-table rows held by the topics (keyed by the HDP's topic uids).
    slots: ComponentSlots,
    /// Restored from a state saved before topics had slots: assign them positionally.
    positional_slots: bool,
}

impl SkillKnowledge {
    /// An empty skill space; `cfg` is the knowledge space's configuration (its model is set to
    /// the HDP here, so the HDP's birth-threshold default applies when none is configured).
    pub fn new(cfg: KnowledgeConfig) -> Result<Self> {
        let cfg = KnowledgeConfig {
            model: ModelKind::Hdp,
            ..cfg
        };
        cfg.validate()?;
        Ok(Self {
            cfg,
            groups: Vec::new(),
            memo: None,
            model: None,
            training: None,
            version: 0,
            slots: ComponentSlots::default(),
            positional_slots: false,
        })
    }

    /// Sets the number of rows of the policy's skill-embedding table (None: unbounded) and
    /// re-assigns the topics' slots (see [`crate::slots`]).
    pub fn set_slot_capacity(&mut self, capacity: Option<usize>) {
        self.slots.capacity = capacity;
        self.sync_slots();
    }

    /// The slot table of the topics.
    pub fn slot_table(&self) -> &ComponentSlots {
        &self.slots
    }

    fn sync_slots(&mut self) {
        let Some(model) = &self.model else {
            return;
        };
        let w = model.beta.to_vec();
        if self.positional_slots {
            self.slots.assign_positional(&model.uids, &w);
        } else {
            self.slots.assign(&model.uids, &w);
        }
    }

    /// `snapshot` of the current model with every topic's uid and slot.
    fn stamp(&self, snapshot: KnowledgeSnapshot) -> KnowledgeSnapshot {
        let Some(model) = &self.model else {
            return snapshot;
        };
        let slots = model.uids.iter().map(|&u| self.slots.slot_of(u)).collect();
        snapshot.with_identity(model.uids.clone(), slots)
    }

    /// Adds task `task`'s group, or replaces its skill latents (`n x D`, n >= 1), and
    /// continues the HDP's memoVB (new topics proposed from the latents, laps, merges);
    /// `task` becomes the task being trained.
    pub fn update(&mut self, task: usize, latents: Array2<f64>) -> Result<&HdpModel> {
        if latents.nrows() == 0 {
            return Err(Error::input(format!(
                "skill latents of task {task}: no rows"
            )));
        }
        if let Some((_, first)) = self.groups.first()
            && first.ncols() != latents.ncols()
        {
            return Err(Error::input(format!(
                "skill latents of task {task}: {} columns, earlier tasks had {}",
                latents.ncols(),
                first.ncols()
            )));
        }
        let pos = self.group_of(task).unwrap_or(self.groups.len());
        let mut memo = match self.memo.take() {
            Some(m) => m,
            None => HdpMemo::new(self.cfg.clone(), latents.ncols())?,
        };
        // On error the engine is left as it was before this update.
        let before = memo.clone();
        if let Err(e) = memo.set_groups(vec![(pos, latents.clone())]) {
            self.memo = Some(before);
            return Err(e);
        }
        let model = HdpModel::from_memo(&memo)?
            .ok_or_else(|| Error::input(format!("skill latents of task {task}: no model")))?;
        self.memo = Some(memo);
        match self.groups.get_mut(pos) {
            Some((_, x)) => *x = latents,
            None => self.groups.push((task, latents)),
        }
        self.version += 1;
        self.training = Some(task);
        self.model = Some(model);
        self.positional_slots = false;
        self.sync_slots();
        Ok(self
            .model
            .as_ref()
            .unwrap_or_else(|| unreachable!("set above")))
    }

    /// The HDP's memoVB engine (None before the first update).
    pub fn memo(&self) -> Option<&HdpMemo> {
        self.memo.as_ref()
    }

    /// The skill mixture of a group the model has not been told the task of, inferred from
    /// skill latents `z` it has seen (`n x D`; the HDP's local step with the learned global
    /// sticks and topics, [`HdpModel::infer_group`]); the top-level mixture `E[beta]` when `z`
    /// has no rows. None before the first update.
    pub fn inferred_snapshot(&self, z: ArrayView2<f64>) -> Result<Option<KnowledgeSnapshot>> {
        match &self.model {
            Some(m) => Ok(Some(self.stamp(m.inferred_snapshot(z, self.version)?))),
            None => Ok(None),
        }
    }

    /// The top-level skill mixture (weights `E[beta]`), the prior of a group with no latents
    /// seen yet; None before the first update.
    pub fn top_snapshot(&self) -> Result<Option<KnowledgeSnapshot>> {
        match &self.model {
            Some(m) => Ok(Some(self.stamp(m.top_snapshot(self.version)?))),
            None => Ok(None),
        }
    }

    /// The fitted HDP (None before the first update).
    pub fn model(&self) -> Option<&HdpModel> {
        self.model.as_ref()
    }

    /// Number of skills K (0 before the first update).
    pub fn k(&self) -> usize {
        self.model.as_ref().map_or(0, HdpModel::k)
    }

    /// Task indices with a group, in group order.
    pub fn tasks(&self) -> Vec<usize> {
        self.groups.iter().map(|(t, _)| *t).collect()
    }

    /// The HDP group of task `task`, if it has one.
    pub fn group_of(&self, task: usize) -> Option<usize> {
        self.groups.iter().position(|(t, _)| *t == task)
    }

    /// The skill latents task `task`'s group holds.
    pub fn latents(&self, task: usize) -> Option<&Array2<f64>> {
        self.groups.iter().find(|(t, _)| *t == task).map(|(_, x)| x)
    }

    /// The task of the latest update (whose mixture is the training prior).
    pub fn training_task(&self) -> Option<usize> {
        self.training
    }

    /// Task `task`'s skill mixture (its group weights over all skills), or the top-level
    /// mixture for a task without a group; None before the first update.
    pub fn snapshot_for(&self, task: usize) -> Result<Option<KnowledgeSnapshot>> {
        let Some(model) = &self.model else {
            return Ok(None);
        };
        let snapshot = match self.group_of(task) {
            Some(g) => model.group_snapshot(g, self.version)?,
            None => model.top_snapshot(self.version)?,
        };
        Ok(Some(self.stamp(snapshot)))
    }
}

/// The format of [`SkillState`] files.
pub const SKILL_STATE_FORMAT: u32 = 1;

/// What a checkpoint keeps of the skill space: every task's group of skill latents, the task
/// being trained, the version and the HDP's memoVB state, so the restored space continues
/// exactly. A state without `hdp` (written before the HDP was incremental) is restored by
/// adding its groups one at a time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkillState {
    /// [`SKILL_STATE_FORMAT`].
    pub format: u32,
    /// Updates so far (the snapshots' version).
    pub version: u64,
    /// The task of the latest update.
    pub training: Option<usize>,
    /// (task index, its skill latents `n x D`), in group order.
    pub groups: Vec<(usize, Array2<f64>)>,
    /// The HDP's memoVB state (absent in older files).
    #[serde(default)]
    pub hdp: Option<HdpMemoState>,
    /// The policy's skill-table rows the topics hold (absent in older files: assigned
    /// positionally on restore, the meaning the table's rows had then).
    #[serde(default)]
    pub slots: Option<ComponentSlots>,
}

impl SkillKnowledge {
    /// What a checkpoint keeps (see [`SkillState`]).
    pub fn state(&self) -> SkillState {
        SkillState {
            format: SKILL_STATE_FORMAT,
            version: self.version,
            training: self.training,
            groups: self.groups.clone(),
            hdp: self.memo.as_ref().map(HdpMemo::to_state),
            slots: Some(self.slots.clone()),
        }
    }

    /// Writes [`Self::state`] as JSON to `path`.
    pub fn save_state(&self, path: &Path) -> Result<()> {
        let json = serde_json::to_vec(&self.state())?;
        std::fs::write(path, json).map_err(|source| Error::Io {
            source,
            path: path.to_path_buf(),
        })
    }

    /// Reads a state written by [`Self::save_state`]; errors name the file and the field.
    pub fn load_state(path: &Path) -> Result<SkillState> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            source,
            path: path.to_path_buf(),
        })?;
        let mut de = serde_json::Deserializer::from_slice(&bytes);
        let state: SkillState =
            serde_path_to_error::deserialize(&mut de).map_err(|e| Error::File {
                reason: format!("not a skill state (field `{}`): {}", e.path(), e.inner()),
                path: path.to_path_buf(),
            })?;
        if state.format != SKILL_STATE_FORMAT {
            return Err(Error::File {
                reason: format!(
                    "field `format`: {} (this build reads {SKILL_STATE_FORMAT})",
                    state.format
                ),
                path: path.to_path_buf(),
            });
        }
        Ok(state)
    }

    /// Replaces this space by `state`: the HDP's memoVB state as saved, or (older files) the
    /// groups added one at a time.
    pub fn restore(&mut self, state: SkillState) -> Result<()> {
        let cols = state.groups.first().map(|(_, x)| x.ncols());
        for (task, x) in &state.groups {
            if x.nrows() == 0 || Some(x.ncols()) != cols || x.iter().any(|v| !v.is_finite()) {
                return Err(Error::input(format!(
                    "skill state: group of task {task} ({} x {}) is empty, ragged or not finite",
                    x.nrows(),
                    x.ncols()
                )));
            }
        }
        if let Some(t) = state.training
            && !state.groups.iter().any(|(g, _)| *g == t)
        {
            return Err(Error::input(format!(
                "skill state: training task {t} has no group"
            )));
        }
        let memo = match (state.hdp, cols) {
            (Some(h), _) => {
                if h.batches.len() != state.groups.len() {
                    return Err(Error::input(format!(
                        "skill state: field `hdp.batches` has {} groups, `groups` {}",
                        h.batches.len(),
                        state.groups.len()
                    )));
                }
                Some(HdpMemo::from_state(self.cfg.clone(), h)?)
            }
            (None, Some(d)) => {
                let mut m = HdpMemo::new(self.cfg.clone(), d)?;
                for (pos, (_, x)) in state.groups.iter().enumerate() {
                    m.set_groups(vec![(pos, x.clone())])?;
                }
                Some(m)
            }
            (None, None) => None,
        };
        let model = match &memo {
            Some(m) => HdpModel::from_memo(m)?,
            None => None,
        };
        self.groups = state.groups;
        self.training = state.training;
        self.version = state.version;
        self.memo = memo;
        self.model = model;
        let mut capacity = self.slots.capacity;
        match state.slots {
            Some(slots) => {
                capacity = capacity.or(slots.capacity);
                self.slots = slots;
                self.positional_slots = false;
            }
            None => {
                self.slots = ComponentSlots::default();
                self.positional_slots = true;
            }
        }
        self.slots.capacity = capacity;
        self.sync_slots();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    fn latents(n: usize, offset: f64) -> Array2<f64> {
        Array2::from_shape_fn((n, 3), |(i, j)| offset + 0.01 * ((i * 3 + j) % 7) as f64)
    }

    #[test]
    fn a_saved_skill_space_restores_to_the_same_mixtures() {
        let cfg = KnowledgeConfig::default();
        let mut space = SkillKnowledge::new(cfg.clone()).unwrap_or_else(|e| panic!("{e}"));
        space
            .update(4, latents(20, -1.0))
            .unwrap_or_else(|e| panic!("{e}"));
        space
            .update(7, latents(20, 1.0))
            .unwrap_or_else(|e| panic!("{e}"));
        let dir = std::env::temp_dir().join(format!("stellar-skills-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let path = dir.join("skills.json");
        space.save_state(&path).unwrap_or_else(|e| panic!("{e}"));
        let state = SkillKnowledge::load_state(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(state, space.state(), "the JSON round trip is exact");
        let mut restored = SkillKnowledge::new(cfg).unwrap_or_else(|e| panic!("{e}"));
        restored.restore(state).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(restored.tasks(), vec![4, 7]);
        assert_eq!(restored.training_task(), Some(7));
        for task in [4, 7, 9] {
            assert_eq!(
                restored
                    .snapshot_for(task)
                    .unwrap_or_else(|e| panic!("{e}")),
                space.snapshot_for(task).unwrap_or_else(|e| panic!("{e}")),
                "task {task}"
            );
        }
        // A wrong field is an error naming the file and the field.
        std::fs::write(
            &path,
            r#"{"format":1,"version":"two","training":null,"groups":[]}"#,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let err = SkillKnowledge::load_state(&path)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains("skills.json") && err.contains("`version`"),
            "{err}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn skills_carry_their_uids_and_slots_through_updates_and_checkpoints() {
        let cfg = KnowledgeConfig::default();
        let mut space = SkillKnowledge::new(cfg.clone()).unwrap_or_else(|e| panic!("{e}"));
        space.set_slot_capacity(Some(4));
        space
            .update(0, latents(40, -3.0))
            .unwrap_or_else(|e| panic!("{e}"));
        let first = space
            .snapshot_for(0)
            .unwrap_or_else(|e| panic!("{e}"))
            .unwrap_or_else(|| panic!("fitted"));
        space
            .update(1, latents(40, 3.0))
            .unwrap_or_else(|e| panic!("{e}"));
        let model = space.model().unwrap_or_else(|| panic!("fitted"));
        for task in [0, 1] {
            let s = space
                .snapshot_for(task)
                .unwrap_or_else(|e| panic!("{e}"))
                .unwrap_or_else(|| panic!("fitted"));
            assert_eq!(
                s.ids, model.uids,
                "task {task}: the snapshot's ids are the uids"
            );
            assert_eq!(s.slots.len(), s.k);
            assert!(s.slots.iter().flatten().all(|&r| r < 4));
            s.validate().unwrap_or_else(|e| panic!("{e}"));
        }
        // A topic of the first update that is still there keeps its slot.
        let now = space.slot_table().clone();
        for (id, slot) in first.ids.iter().zip(&first.slots) {
            if model.uids.contains(id) && now.slot_of(*id).is_some() {
                assert_eq!(now.slot_of(*id), *slot, "topic {id}");
            }
        }
        // The checkpoint keeps the table; a state without one gets positional slots.
        let state = space.state();
        let mut restored = SkillKnowledge::new(cfg.clone()).unwrap_or_else(|e| panic!("{e}"));
        restored
            .restore(state.clone())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(restored.slot_table(), space.slot_table());
        let mut old = SkillKnowledge::new(cfg).unwrap_or_else(|e| panic!("{e}"));
        old.set_slot_capacity(Some(4));
        old.restore(SkillState {
            slots: None,
            ..state
        })
        .unwrap_or_else(|e| panic!("{e}"));
        let s = old
            .top_snapshot()
            .unwrap_or_else(|e| panic!("{e}"))
            .unwrap_or_else(|| panic!("fitted"));
        let table = s.for_table(4);
        let want: Vec<Option<usize>> = (0..table.k).map(Some).collect();
        assert_eq!(table.slots, want, "positional, as before slots");
    }
}
