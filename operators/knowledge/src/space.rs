//! The knowledge space of a continual run (Algorithm 2, "update knowledge parameters"): the
//! task-level DP mixture fitted by memoVB over the latents of every task, and for TS-Stellar
//! the skill-level HDP with one group per task.
//!
//! A task's first update adds its latents as new memoVB batches (old tasks' batches and
//! components persist, births add components); its later updates replace those batches'
//! points with fresh latents from the VAE that has moved on (`SS - SS_old[b] + SS_new[b]`).
//! Every update re-seeds the move RNG with the seed the caller derives from (run seed, task,
//! round), so a round's moves depend only on the state a checkpoint holds.

use std::ops::Range;

use ndarray::{Array2, ArrayView2};

use crate::config::{KnowledgeConfig, ModelKind};
use crate::error::{Error, Result};
use crate::memo::MemoVb;
use crate::skills::{SkillKnowledge, SkillState};

/// Which levels the space has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpaceKind {
    /// T-Stellar (and w/o VAE): the task-level DP mixture.
    Tasks,
    /// TS-Stellar: the task-level DP mixture and the skill-level HDP.
    TasksAndSkills,
}

/// What one update did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KnowledgeRound {
    /// The task whose latents were fitted.
    pub task: usize,
    /// The memoVB batches that hold this task's latents.
    pub batches: Range<usize>,
    /// Components after the update.
    pub k: usize,
}

/// The task DP (memoVB) and, for TS-Stellar, the skill HDP.
#[derive(Debug)]
pub struct KnowledgeSpace {
    memo: MemoVb,
    skills: Option<SkillKnowledge>,
    /// The task being fitted and the memoVB batches its latents occupy.
    current: Option<(usize, Range<usize>)>,
    /// Rows of the policy's knowledge-embedding tables (None: unbounded).
    slot_capacity: Option<usize>,
}

impl KnowledgeSpace {
    /// An empty space for `d`-dimensional latents.
    pub fn new(cfg: KnowledgeConfig, d: usize, kind: SpaceKind) -> Result<Self> {
        let skills = match kind {
            SpaceKind::Tasks => None,
            SpaceKind::TasksAndSkills => Some(SkillKnowledge::new(cfg.clone())?),
        };
        let dp = KnowledgeConfig {
            model: ModelKind::Dpmm,
            ..cfg
        };
        Ok(Self {
            memo: MemoVb::new(dp, d)?,
            skills,
            current: None,
            slot_capacity: None,
        })
    }

    /// The space for a policy whose knowledge-embedding tables have `rows` rows (its
    /// `knowledge.max_components`): the components' slots ([`crate::slots`]) stay below it.
    pub fn with_slots(mut self, rows: usize) -> Self {
        self.slot_capacity = Some(rows);
        self.memo.set_slot_capacity(Some(rows));
        if let Some(s) = self.skills.as_mut() {
            s.set_slot_capacity(Some(rows));
        }
        self
    }

    /// A space restored from a checkpoint's memoVB state and (TS-Stellar) skill state. The
    /// next update starts a new task.
    pub fn restore(&mut self, memo: MemoVb, skills: Option<SkillState>) -> Result<()> {
        if memo.d() != self.memo.d() {
            return Err(Error::input(format!(
                "the saved knowledge space has D = {}, this run D = {}",
                memo.d(),
                self.memo.d()
            )));
        }
        match (self.skills.as_mut(), skills) {
            (Some(space), Some(state)) => space.restore(state)?,
            (None, None) => {}
            (Some(_), None) => {
                return Err(Error::input(
                    "this variant (TS-Stellar) needs a skill space; the checkpoint has none",
                ));
            }
            (None, Some(_)) => {
                return Err(Error::input(
                    "the checkpoint has a skill space; this variant has none",
                ));
            }
        }
        self.memo = memo;
        if let Some(rows) = self.slot_capacity {
            self.memo.set_slot_capacity(Some(rows));
        }
        self.current = None;
        Ok(())
    }

    /// Fits task `task`'s fresh latents: the task-level latents `z_task` (`n x D`) through
    /// memoVB and, for TS-Stellar, the skill latents `z_skill` as the task's HDP group. Every
    /// update re-seeds memoVB's move RNG with `moves_seed` (the caller derives it from the run's
    /// seed, the task and the round), so a round's moves depend only on the state a checkpoint
    /// holds, at a task boundary or inside a task.
    pub fn update(
        &mut self,
        task: usize,
        moves_seed: u64,
        z_task: ArrayView2<f64>,
        z_skill: Option<Array2<f64>>,
    ) -> Result<KnowledgeRound> {
        self.memo.reseed(moves_seed);
        let batches = match self.current.clone() {
            Some((t, batches)) if t == task => {
                let ids: Vec<usize> = batches.clone().collect();
                self.memo.replace_batches(&ids, z_task)?;
                batches
            }
            _ => {
                let before = self.memo.batches().len();
                self.memo.warm_start(z_task)?;
                before..self.memo.batches().len()
            }
        };
        self.current = Some((task, batches.clone()));
        match (self.skills.as_mut(), z_skill) {
            (Some(skills), Some(z)) => {
                skills.update(task, z)?;
            }
            (None, None) => {}
            (Some(_), None) => {
                return Err(Error::input(format!(
                    "task {task}: TS-Stellar's update needs skill latents"
                )));
            }
            (None, Some(_)) => {
                return Err(Error::input(format!(
                    "task {task}: skill latents given to a space without a skill level"
                )));
            }
        }
        Ok(KnowledgeRound {
            task,
            batches,
            k: self.memo.k(),
        })
    }

    /// A space restored from a checkpoint taken inside task `task`, whose latents are memoVB's
    /// batches `batches` (the next update replaces them, as an uninterrupted run's would).
    pub fn restore_in_task(
        &mut self,
        memo: MemoVb,
        skills: Option<SkillState>,
        task: usize,
        batches: Range<usize>,
    ) -> Result<()> {
        if batches.end > memo.batches().len() || batches.is_empty() {
            return Err(Error::input(format!(
                "task {task}'s latents are memoVB batches {batches:?}, but the saved space \
                 has {} batches",
                memo.batches().len()
            )));
        }
        self.restore(memo, skills)?;
        self.current = Some((task, batches));
        Ok(())
    }

    /// The task being fitted and its memoVB batches (None before the first update and after
    /// a restore at a task boundary).
    pub fn current(&self) -> Option<(usize, Range<usize>)> {
        self.current.clone()
    }

    /// The task-level memoVB engine.
    pub fn memo(&self) -> &MemoVb {
        &self.memo
    }

    /// The skill-level HDP (TS-Stellar only).
    pub fn skills(&self) -> Option<&SkillKnowledge> {
        self.skills.as_ref()
    }
}
