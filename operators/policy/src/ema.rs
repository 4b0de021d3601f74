//! An exponential moving average of the trainable weights, the weights evaluation uses.
//!
//! Diffusion policies are evaluated with EMA weights (Chi et al.'s Diffusion Policy, MoDE):
//! the average of the last few hundred steps is smoother than the last step's weights. Each
//! trainable variable `x` has a shadow `ema.x`, a non-trainable variable of the same var
//! store, so checkpoints carry it and a resume continues it exactly. The decay warms up
//! within each task as `min(decay, (1 + t) / (10 + t))` at the task's step `t`, so the
//! average follows the weights closely when a task starts and is a function of the step
//! index alone.
//!
//! Evaluation mode swaps the shadows in (the policy's `set_training(false)`) and training
//! mode swaps them back, so every evaluation-mode use (rollouts, offline scores, inspection,
//! deployment) sees the averaged weights and the optimiser never does.

use tch::{Tensor, nn};

/// The shadows of a policy's trainable variables.
#[derive(Debug)]
pub struct Ema {
    decay: f64,
    pairs: Vec<(String, Tensor, Tensor)>,
    swapped: bool,
}

/// The var-store name of the shadow of variable `name`.
pub fn shadow_name(name: &str) -> String {
    format!("ema.{name}")
}

impl Ema {
    /// Shadows (copies) of every trainable variable of `vs`, under `ema.`.
    pub fn new(vs: &nn::VarStore, decay: f64) -> Self {
        let named = vs.variables();
        let mut trainable: Vec<(String, Tensor)> = vs
            .trainable_variables()
            .into_iter()
            .filter_map(|param| {
                named
                    .iter()
                    .find(|(_, t)| t.data_ptr() == param.data_ptr())
                    .map(|(n, _)| (n.clone(), param))
            })
            .collect();
        trainable.sort_by(|a, b| a.0.cmp(&b.0));
        let root = vs.root();
        let pairs = trainable
            .into_iter()
            .map(|(name, param)| {
                let mut path = &root / "ema";
                let mut parts: Vec<&str> = name.split('.').collect();
                let last = parts.pop().unwrap_or("w");
                for part in parts {
                    path = &path / part;
                }
                let shadow = path.add(last, param.detach().copy(), false);
                (name, param, shadow)
            })
            .collect();
        Ema {
            decay,
            pairs,
            swapped: false,
        }
    }

    /// The decay used after the task's step `step` (0-based).
    pub fn decay_at(&self, step: usize) -> f64 {
        let t = step as f64;
        self.decay.min((1.0 + t) / (10.0 + t))
    }

    /// Moves every shadow towards its variable after the task's step `step`.
    pub fn update(&mut self, step: usize) {
        let d = self.decay_at(step);
        if self.swapped {
            return;
        }
        tch::no_grad(|| {
            for (_, param, shadow) in &mut self.pairs {
                let _ = shadow.g_mul_scalar_(d);
                let _ = shadow.g_add_(&(param.detach() * (1.0 - d)));
            }
        });
    }

    /// Exchanges the variables' values with their shadows' (evaluation in, training out).
    pub fn swap(&mut self) {
        tch::no_grad(|| {
            for (_, param, shadow) in &mut self.pairs {
                let held = param.detach().copy();
                param.copy_(shadow);
                shadow.copy_(&held);
            }
        });
        self.swapped = !self.swapped;
    }

    /// Whether the shadows are in the variables now (evaluation mode).
    pub fn swapped(&self) -> bool {
        self.swapped
    }

    /// Names of the variables with a shadow.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.pairs.iter().map(|(n, _, _)| n.as_str())
    }
}
