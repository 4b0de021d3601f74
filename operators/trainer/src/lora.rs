//! Sequential LoRA (Hu et al. 2022), the paper's SeqLoRA baseline: from the second task on,
//! every linear layer's weight `W` learns the task only through a low-rank update,
//! `W = W0 + (alpha / r) B A` with `A: [r, in]`, `B: [out, r]`, while everything else (`W0`,
//! biases, norms, convolutions) stays frozen; after the task the update stays in `W` (merged)
//! and the next task starts new adapters on the merged weights. The first task has nothing to
//! adapt from, so it trains the whole network as ER does.
//!
//! The adapters live here, not in the network: the network keeps its plain linear layers
//! (the same modules, names and checkpoints as ER), and each step writes `W0 + s B A` into
//! `W`, takes the loss's gradient with respect to `W` and maps it to the adapters by the chain
//! rule (`dL/dB = s (dL/dW) A^T`, `dL/dA = s B^T (dL/dW)`), which is exactly the gradient a
//! LoRA module would get. A (PEFT's Kaiming-uniform, bound `1 / sqrt(in)`) is drawn from the
//! run's seed and the task, and B starts at 0, so a task starts from the merged weights.

use std::collections::HashMap;
use std::path::Path;

use safetensors::SafeTensors;
use tch::{Tensor, nn::VarStore};

use crate::adamw::{AdamW, AdamWConfig};
use crate::error::{Error, Result};

/// LoRA's size: Stellar's `[train.lora]` table (rank 0, the default, means no adapters; the
/// `seqlora` variant uses [`LoraConfig::seqlora`] unless the table sets a rank).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoraConfig {
    /// Rank `r` of every adapter (0: none).
    #[serde(default)]
    pub rank: usize,
    /// The update is scaled by `alpha / r`.
    #[serde(default = "default_alpha")]
    pub alpha: f64,
}

fn default_alpha() -> f64 {
    16.0
}

impl Default for LoraConfig {
    fn default() -> Self {
        Self {
            rank: 0,
            alpha: default_alpha(),
        }
    }
}

impl LoraConfig {
    /// SeqLoRA's adapters: rank 16 (the paper gives no rank), `alpha = 16` (scale 1).
    pub fn seqlora() -> Self {
        Self {
            rank: 16,
            alpha: 16.0,
        }
    }

    /// Whether no adapters are used (rank 0).
    pub fn is_off(&self) -> bool {
        self.rank == 0
    }

    /// The update's scale `alpha / r`.
    pub fn scale(&self) -> f64 {
        self.alpha / self.rank.max(1) as f64
    }
}

/// The weights LoRA adapts in `vs`: every trainable 2-D `weight` (the linear layers; not the
/// EMA's shadows), sorted by name.
pub fn adapted_weights(vs: &VarStore) -> Vec<(String, Tensor)> {
    let trainable: Vec<usize> = vs
        .trainable_variables()
        .iter()
        .map(|t| t.data_ptr() as usize)
        .collect();
    let mut out: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .filter(|(name, t)| {
            (name == "weight" || name.ends_with(".weight"))
                && t.dim() == 2
                && trainable.contains(&(t.data_ptr() as usize))
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

struct Layer {
    name: String,
    /// The network's own weight, overwritten with `base + s B A` after every step.
    weight: Tensor,
    /// `W0`: the weight when the task started.
    base: Tensor,
    a: Tensor,
    b: Tensor,
}

/// One task's adapters with their AdamW.
pub struct LoraAdapters {
    layers: Vec<Layer>,
    scale: f64,
    opt: AdamW,
}

/// Metadata key of the format tag of [`LoraAdapters::state_bytes`].
const FORMAT_KEY: &str = "format";
/// Format tag of the saved adapters.
const FORMAT: &str = "stellar-lora-v1";

impl LoraAdapters {
    /// New adapters on every linear weight of `vs` (in training mode: the live weights, not
    /// the EMA's), A drawn with torch's generator seeded `seed`, B zero.
    pub fn new(vs: &VarStore, cfg: LoraConfig, adamw: AdamWConfig, seed: u64) -> Self {
        tch::manual_seed(seed as i64);
        let r = cfg.rank as i64;
        let layers: Vec<Layer> = tch::no_grad(|| {
            adapted_weights(vs)
                .into_iter()
                .map(|(name, weight)| {
                    let (out, inp) = (weight.size()[0], weight.size()[1]);
                    let opts = (weight.kind(), weight.device());
                    let bound = 1.0 / (inp as f64).sqrt();
                    let a = Tensor::empty([r, inp], opts).uniform_(-bound, bound);
                    let b = Tensor::zeros([out, r], opts);
                    Layer {
                        base: weight.detach().copy(),
                        name,
                        weight,
                        a,
                        b,
                    }
                })
                .collect()
        });
        let params = layers.iter().flat_map(|l| {
            [
                (format!("lora_a/{}", l.name), l.a.shallow_clone()),
                (format!("lora_b/{}", l.name), l.b.shallow_clone()),
            ]
        });
        let opt = AdamW::over(params.collect::<Vec<_>>(), adamw);
        Self {
            layers,
            scale: cfg.scale(),
            opt,
        }
    }

    /// How many weights carry an adapter.
    pub fn len(&self) -> usize {
        self.layers.len()
    }

    /// Whether no weight carries one.
    pub fn is_empty(&self) -> bool {
        self.layers.is_empty()
    }

    /// Sets the learning rate of the next steps.
    pub fn set_lr(&mut self, lr: f64) {
        self.opt.set_lr(lr);
    }

    /// One step on `loss`: the gradient with respect to every adapted weight, mapped to its
    /// adapters, clipped to global norm `max_norm` (0: none), AdamW on the adapters, then the
    /// merged weights written back.
    pub fn backward_step(&mut self, loss: &Tensor, max_norm: f64) -> Result<()> {
        let weights: Vec<&Tensor> = self.layers.iter().map(|l| &l.weight).collect();
        let grads_w = Tensor::f_run_backward(&[loss], &weights, false, false)?;
        let s = self.scale;
        let grads: Vec<Tensor> = tch::no_grad(|| {
            self.layers
                .iter()
                .zip(&grads_w)
                .flat_map(|(l, gw)| {
                    if gw.defined() {
                        [l.b.tr().mm(gw) * s, gw.mm(&l.a.tr()) * s]
                    } else {
                        [gw.shallow_clone(), gw.shallow_clone()]
                    }
                })
                .collect()
        });
        self.opt.step_with(&grads, max_norm)?;
        self.apply();
        Ok(())
    }

    /// Writes `W = W0 + s B A` into every adapted weight.
    pub fn apply(&self) {
        tch::no_grad(|| {
            for l in &self.layers {
                let merged = &l.base + l.b.mm(&l.a) * self.scale;
                let _ = l.weight.shallow_clone().copy_(&merged);
            }
        });
    }

    /// The adapters, the task's base weights and AdamW's moments as safetensors bytes
    /// (`path` names the file in errors).
    pub fn state_bytes(&self, path: &Path) -> Result<Vec<u8>> {
        let extra: Vec<(String, Tensor)> = self
            .layers
            .iter()
            .map(|l| (format!("lora_base/{}", l.name), l.base.shallow_clone()))
            .chain(self.layers.iter().flat_map(|l| {
                [
                    (format!("lora_a/{}", l.name), l.a.shallow_clone()),
                    (format!("lora_b/{}", l.name), l.b.shallow_clone()),
                ]
            }))
            .collect();
        let mut meta = HashMap::from([(FORMAT_KEY.to_owned(), FORMAT.to_owned())]);
        meta.extend(self.opt.state_metadata());
        let tensors = self.opt.state_tensors().into_iter().chain(extra);
        Ok(stellar_policy::checkpoint::tensors_to_bytes(
            tensors, meta, path,
        )?)
    }

    /// Restores what [`LoraAdapters::state_bytes`] wrote to `path`, then writes the merged
    /// weights (equal, bit for bit, to those the checkpoint's policy holds).
    pub fn load_state(&mut self, bytes: &[u8], path: &Path) -> Result<()> {
        let bad = |reason: String| Error::Data(format!("{}: {reason}", path.display()));
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| bad(e.to_string()))?;
        let format = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get(FORMAT_KEY).cloned());
        if format.as_deref() != Some(FORMAT) {
            return Err(bad(format!(
                "metadata `{FORMAT_KEY}` is {format:?}, expected {FORMAT} (a checkpoint of a \
                 task trained with LoRA adapters)"
            )));
        }
        let st = SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
        for l in &mut self.layers {
            for (prefix, dst) in [
                ("lora_base", &mut l.base),
                ("lora_a", &mut l.a),
                ("lora_b", &mut l.b),
            ] {
                let name = format!("{prefix}/{}", l.name);
                stellar_policy::checkpoint::copy_tensor_into(&st, &name, dst, path)?;
            }
        }
        self.opt
            .load_state_tensors(&st, &meta_map(&meta), 3 * self.layers.len(), path)?;
        self.apply();
        Ok(())
    }
}

fn meta_map(meta: &safetensors::tensor::Metadata) -> HashMap<String, String> {
    meta.metadata().clone().unwrap_or_default()
}
