//! Normalisation of the proprio state and of the actions, from the data trained on so far.
//!
//! A continual learner cannot normalise with statistics of tasks still to come, and a run that
//! follows an open stream or continues a finished one must equal the batch run. So the policy
//! keeps running statistics (count, mean and variance per dimension) of every sample it has
//! been trained on, merges a task's own samples in when the task starts, and fixes the affine
//! maps `(x - shift) / scale` from them for the whole task. Statistics and maps are non-trainable
//! variables of the policy's var store: they travel with every checkpoint, so a resume inside
//! a task uses the maps the task started with.
//!
//! A dimension that has not varied yet (standard deviation under [`MIN_STD`]) is only shifted,
//! so a constant input is not blown up by a tiny variance.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn};

use crate::error::{Error, Result};

/// Standard deviations below this count as constant: such a dimension is shifted, not scaled.
pub const MIN_STD: f64 = 1e-3;

/// Which inputs the policy normalises: the `[model.normalize]` table.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NormalizeConfig {
    /// The proprio state, to zero mean and unit variance per dimension.
    #[serde(default)]
    pub state: bool,
    /// The actions (the denoiser's targets), to zero mean and `sigma_data` standard deviation
    /// per dimension, so they match the EDM preconditioning's assumption.
    #[serde(default)]
    pub actions: bool,
}

/// Running statistics and the fixed map of one quantity (`dim` values per sample).
#[derive(Debug)]
struct Affine {
    count: Tensor,
    mean: Tensor,
    var: Tensor,
    shift: Tensor,
    scale: Tensor,
    target_std: f64,
}

impl Affine {
    fn new(p: nn::Path, dim: i64, target_std: f64) -> Self {
        Affine {
            count: p.zeros_no_train("count", &[1]),
            mean: p.zeros_no_train("mean", &[dim]),
            var: p.zeros_no_train("var", &[dim]),
            shift: p.zeros_no_train("shift", &[dim]),
            scale: p.ones_no_train("scale", &[dim]),
            target_std,
        }
    }

    /// Merges `rows [N, dim]` into the statistics (Chan et al.'s pairwise update, in f64; the
    /// variables hold f32 like every saved tensor) and fixes the map from all of them.
    fn observe(&mut self, rows: &Tensor) {
        tch::no_grad(|| {
            let rows = rows.to_kind(Kind::Double);
            let n_b = rows.size()[0] as f64;
            let mean_b = rows.mean_dim(0, false, Kind::Double);
            let var_b = (&rows - &mean_b).square().mean_dim(0, false, Kind::Double);
            let n_a = self.count.double_value(&[0]);
            let mean_a = self.mean.to_kind(Kind::Double);
            let var_a = self.var.to_kind(Kind::Double);
            let n = n_a + n_b;
            let delta = &mean_b - &mean_a;
            let mean = &mean_a + &delta * (n_b / n);
            let var = (var_a * n_a + var_b * n_b + delta.square() * (n_a * n_b / n)) / n;
            let _ = self.count.fill_(n);
            self.mean.copy_(&mean);
            self.var.copy_(&var);
            let std = var.sqrt();
            let constant = std.lt(MIN_STD);
            let scale = (std / self.target_std).where_scalarother(&constant.logical_not(), 1.0);
            self.shift.copy_(&mean);
            self.scale.copy_(&scale);
        });
    }

    fn dim(&self) -> i64 {
        self.mean.size()[0]
    }

    fn normalize(&self, x: &Tensor) -> Tensor {
        (x - &self.shift) / &self.scale
    }

    fn denormalize(&self, x: &Tensor) -> Tensor {
        x * &self.scale + &self.shift
    }
}

/// The policy's normalisers (those [`NormalizeConfig`] turns on).
#[derive(Debug)]
pub struct Normalizers {
    state: Option<Affine>,
    actions: Option<Affine>,
}

impl Normalizers {
    /// Builds the enabled normalisers under `p / "normalize"` (none: no variables at all, so
    /// the var store is as it was without normalisation).
    pub fn new(
        p: &nn::Path,
        cfg: NormalizeConfig,
        proprio_dim: i64,
        action_dim: i64,
        sigma_data: f64,
    ) -> Self {
        let p = p / "normalize";
        Normalizers {
            state: cfg
                .state
                .then(|| Affine::new(&p / "state", proprio_dim, 1.0)),
            actions: cfg
                .actions
                .then(|| Affine::new(&p / "actions", action_dim, sigma_data)),
        }
    }

    /// Adds a task's samples, `states [N, P]` and `actions [N, A]` (one action per sample,
    /// so each demonstrated step counts once), and fixes the maps for the task.
    pub fn observe(&mut self, states: &Tensor, actions: &Tensor) -> Result<()> {
        let check = |name: &str, t: &Tensor, a: &Option<Affine>| -> Result<()> {
            if let Some(a) = a {
                let want = a.dim();
                if t.dim() != 2 || t.size()[1] != want || t.size()[0] == 0 {
                    return Err(Error::shape(name, format!("[N > 0, {want}]"), t.size()));
                }
            }
            Ok(())
        };
        check("normalize.state", states, &self.state)?;
        check("normalize.actions", actions, &self.actions)?;
        if let Some(s) = &mut self.state {
            s.observe(&states.to_device(s.mean.device()));
        }
        if let Some(a) = &mut self.actions {
            a.observe(&actions.to_device(a.mean.device()));
        }
        Ok(())
    }

    /// Whether any normaliser is on.
    pub fn enabled(&self) -> bool {
        self.state.is_some() || self.actions.is_some()
    }

    /// The state as the networks see it.
    pub fn state(&self, proprio: &Tensor) -> Tensor {
        match &self.state {
            Some(a) => a.normalize(proprio),
            None => proprio.shallow_clone(),
        }
    }

    /// Demonstrated actions `[B, chunk, A]` as the denoiser's targets.
    pub fn actions(&self, actions: &Tensor) -> Tensor {
        match &self.actions {
            Some(a) => a.normalize(actions),
            None => actions.shallow_clone(),
        }
    }

    /// Sampled actions back in the environment's units.
    pub fn denormalize_actions(&self, actions: &Tensor) -> Tensor {
        match &self.actions {
            Some(a) => a.denormalize(actions),
            None => actions.shallow_clone(),
        }
    }
}
