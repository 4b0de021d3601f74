//! AdamW written out in tch, with its state in the open.
//!
//! tch's optimisers live inside libtorch and expose no state, so a run could not be resumed
//! inside a task with the optimiser's moments. This one follows libtorch's `torch::optim::AdamW`
//! (decoupled weight decay, bias-corrected moments, no amsgrad) operation by operation, on the
//! policy's trainable variables; its moments and step count go into checkpoints as safetensors.
//! It agrees with libtorch's to rounding (libtorch fuses `a + alpha * b` where tch's API cannot,
//! a last-bit difference; `tests/adamw.rs` compares the two), and bit for bit with itself across
//! a save and a load, which is what exact resume needs.

use std::collections::HashMap;
use std::path::Path;

use safetensors::SafeTensors;
use tch::{Tensor, nn::VarStore};

use crate::error::{Error, Result};

/// Metadata key of the step count in the saved state.
const STEP_KEY: &str = "adamw_step";
/// Metadata key of the format tag.
const FORMAT_KEY: &str = "format";
/// Format tag of the saved state.
const FORMAT: &str = "stellar-adamw-v1";

/// AdamW's hyperparameters (libtorch's defaults but for the learning rate and weight decay).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamWConfig {
    /// Learning rate.
    pub lr: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Added to the denominator.
    pub eps: f64,
}

impl AdamWConfig {
    /// libtorch's AdamW defaults with learning rate `lr` and weight decay `weight_decay`.
    pub fn new(lr: f64, weight_decay: f64) -> Self {
        Self {
            lr,
            weight_decay,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

struct Slot {
    name: String,
    param: Tensor,
    exp_avg: Tensor,
    exp_avg_sq: Tensor,
}

/// AdamW over a [`VarStore`]'s trainable variables (those present when it is built).
pub struct AdamW {
    cfg: AdamWConfig,
    slots: Vec<Slot>,
    step: u64,
}

impl AdamW {
    /// Fresh moments (zeros) for every trainable variable of `vs`, in the store's order (the
    /// order the gradient norm sums in, as tch's clipping does).
    pub fn new(vs: &VarStore, cfg: AdamWConfig) -> Self {
        let named = vs.variables();
        let params = vs.trainable_variables().into_iter().map(|param| {
            let name = named
                .iter()
                .find(|(_, t)| t.data_ptr() == param.data_ptr())
                .map(|(n, _)| n.clone())
                .unwrap_or_default();
            (name, param)
        });
        Self::over(params, cfg)
    }

    /// Fresh moments for the named tensors `params` (each a leaf the caller owns, such as
    /// LoRA adapters; its name keys its moments in the saved state), in the given order.
    pub fn over(params: impl IntoIterator<Item = (String, Tensor)>, cfg: AdamWConfig) -> Self {
        let slots = params
            .into_iter()
            .map(|(name, param)| Slot {
                name,
                exp_avg: param.zeros_like(),
                exp_avg_sq: param.zeros_like(),
                param,
            })
            .collect();
        Self {
            cfg,
            slots,
            step: 0,
        }
    }

    /// Sets the learning rate of the next steps (a schedule's rate of the coming step).
    pub fn set_lr(&mut self, lr: f64) {
        self.cfg.lr = lr;
    }

    /// Steps taken.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// One optimisation step on `loss`: its gradients with respect to the variables
    /// (autograd's, as `backward` computes them, but returned rather than accumulated, so a
    /// variable the loss does not reach this step has none, as with libtorch's
    /// `zero_grad(set_to_none)`), clipped to global L2 norm `max_norm` (0: no clipping), then
    /// the AdamW update.
    pub fn backward_step(&mut self, loss: &Tensor, max_norm: f64) -> Result<()> {
        let params: Vec<&Tensor> = self.slots.iter().map(|s| &s.param).collect();
        let grads = Tensor::f_run_backward(&[loss], &params, false, false)?;
        if max_norm > 0.0 {
            clip_grad_norm(&grads, max_norm)?;
        }
        self.update(&grads);
        Ok(())
    }

    /// Clips `grads` (one per tensor, in order) to global L2 norm `max_norm` (0: no
    /// clipping), then takes the AdamW update with them: for callers that compute the
    /// gradients themselves.
    pub fn step_with(&mut self, grads: &[Tensor], max_norm: f64) -> Result<()> {
        if max_norm > 0.0 {
            clip_grad_norm(grads, max_norm)?;
        }
        self.update(grads);
        Ok(())
    }

    /// The AdamW update with `grads` (one per variable, undefined where there is none: that
    /// variable and its moments are left alone).
    fn update(&mut self, grads: &[Tensor]) {
        self.step += 1;
        let AdamWConfig {
            lr,
            weight_decay,
            beta1,
            beta2,
            eps,
        } = self.cfg;
        let t = self.step as f64;
        let bias1 = 1.0 - beta1.powf(t);
        let bias2 = 1.0 - beta2.powf(t);
        let step_size = lr / bias1;
        tch::no_grad(|| {
            for (s, grad) in self.slots.iter_mut().zip(grads) {
                if !grad.defined() {
                    continue;
                }
                let _ = s.param.g_mul_scalar_(1.0 - lr * weight_decay);
                let _ = s.exp_avg.g_mul_scalar_(beta1);
                let _ = s.exp_avg.g_add_(&(grad * (1.0 - beta1)));
                let _ = s.exp_avg_sq.g_mul_scalar_(beta2);
                let _ = s.exp_avg_sq.g_add_(&(grad * (1.0 - beta2) * grad));
                let denom = s.exp_avg_sq.sqrt() / bias2.sqrt() + eps;
                let _ = s.param.g_add_(&((&s.exp_avg / denom) * (-step_size)));
            }
        });
    }

    /// The moments and step count as safetensors bytes (`path` names the file in errors).
    pub fn state_bytes(&self, path: &Path) -> Result<Vec<u8>> {
        let mut meta = self.state_metadata();
        meta.insert(FORMAT_KEY.to_owned(), FORMAT.to_owned());
        Ok(stellar_policy::checkpoint::tensors_to_bytes(
            self.state_tensors(),
            meta,
            path,
        )?)
    }

    /// The moments by name (`exp_avg/<variable>`, `exp_avg_sq/<variable>`), for a caller that
    /// saves them beside its own tensors.
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        self.slots
            .iter()
            .flat_map(|s| {
                [
                    (format!("exp_avg/{}", s.name), s.exp_avg.shallow_clone()),
                    (
                        format!("exp_avg_sq/{}", s.name),
                        s.exp_avg_sq.shallow_clone(),
                    ),
                ]
            })
            .collect()
    }

    /// The step count as safetensors metadata.
    pub fn state_metadata(&self) -> HashMap<String, String> {
        HashMap::from([(STEP_KEY.to_owned(), self.step.to_string())])
    }

    /// Restores moments and step count from [`AdamW::state_bytes`] read from `path`: every
    /// variable's two moments must be there with its shape.
    pub fn load_state(&mut self, bytes: &[u8], path: &Path) -> Result<()> {
        let bad = |reason: String| Error::Data(format!("{}: {reason}", path.display()));
        let st = SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| bad(e.to_string()))?;
        let meta = meta
            .metadata()
            .clone()
            .ok_or_else(|| bad("no metadata".into()))?;
        if meta.get(FORMAT_KEY).map(String::as_str) != Some(FORMAT) {
            return Err(bad(format!(
                "metadata `{FORMAT_KEY}` is {:?}, expected {FORMAT}",
                meta.get(FORMAT_KEY)
            )));
        }
        self.load_state_tensors(&st, &meta, 0, path)
    }

    /// Restores the moments from `st` and the step count from `meta` (as
    /// [`AdamW::state_tensors`] and [`AdamW::state_metadata`] wrote them); `st` holds `extra`
    /// tensors of the caller's beside them.
    pub fn load_state_tensors(
        &mut self,
        st: &SafeTensors<'_>,
        meta: &HashMap<String, String>,
        extra: usize,
        path: &Path,
    ) -> Result<()> {
        let bad = |reason: String| Error::Data(format!("{}: {reason}", path.display()));
        let step: u64 = meta
            .get(STEP_KEY)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| bad(format!("metadata `{STEP_KEY}` is missing or not a count")))?;
        if st.len() != 2 * self.slots.len() + extra {
            return Err(bad(format!(
                "{} tensors, the policy has {} trainable variables (2 moments each)",
                st.len() - extra.min(st.len()),
                self.slots.len()
            )));
        }
        for s in &mut self.slots {
            for (prefix, dst) in [
                ("exp_avg", &mut s.exp_avg),
                ("exp_avg_sq", &mut s.exp_avg_sq),
            ] {
                let name = format!("{prefix}/{}", s.name);
                stellar_policy::checkpoint::copy_tensor_into(st, &name, dst, path)?;
            }
        }
        self.step = step;
        Ok(())
    }
}

/// Scales `grads` in place so that their global L2 norm is at most `max` (tch's
/// `clip_grad_norm`: the norm of the per-tensor norms, coefficient `max / (norm + 1e-6)`).
fn clip_grad_norm(grads: &[Tensor], max: f64) -> Result<()> {
    tch::no_grad(|| {
        let norms: Vec<Tensor> = grads
            .iter()
            .filter(|g| g.defined())
            .map(Tensor::norm)
            .collect();
        if norms.is_empty() {
            return Ok(());
        }
        let total = f64::try_from(Tensor::stack(&norms, 0).norm())?;
        let coef = max / (total + 1e-6);
        if coef < 1.0 {
            for g in grads.iter().filter(|g| g.defined()) {
                let _ = g.shallow_clone().g_mul_scalar_(coef);
            }
        }
        Ok(())
    })
}
