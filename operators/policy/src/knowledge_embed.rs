//! The knowledge token (paper Section 3.4): the relation embedding
//! f_R = sum_k p_k |z - mu_k|, the top-K semantic embedding f_S = sum_{k in TopK(p)} p_k Embed(k),
//! where Embed(k) is the table row component k holds (its slot, which follows the component
//! through the knowledge space's reorders, merges and births, not its position),
//! and e_know = Linear([z || f_R || f_S]). TS-Stellar concatenates one such triple per level
//! (task, skill) before the projection.

use tch::{Kind, Tensor, nn, nn::Module};

use crate::config::{PolicyConfig, RoutingAblation};
use crate::prior::KnowledgePrior;

/// f_R for latents `z [B, D]`, responsibilities `p [B, K]` and the prior's means.
pub fn relation_embedding(z: &Tensor, p: &Tensor, prior: &dyn KnowledgePrior) -> Tensor {
    let dist = (z.unsqueeze(1) - prior.means().unsqueeze(0)).abs(); // [B, K, D]
    (dist * p.unsqueeze(-1)).sum_dim_intlist(1, false, Kind::Float)
}

/// Per-level part of the knowledge embedding: the learnable component table.
#[derive(Debug)]
struct Level {
    table: nn::Embedding,
}

/// Builds e_know from one or two (latent, prior) levels.
#[derive(Debug)]
pub struct KnowledgeEmbedding {
    levels: Vec<Level>,
    proj: nn::Linear,
    top_k: i64,
    routing: RoutingAblation,
}

impl KnowledgeEmbedding {
    /// `levels` is 1 (T-Stellar and its ablations) or 2 (TS-Stellar). Sub-paths:
    /// `p / "embed{i}"` (component table of level i), `p / "proj"`.
    pub fn new(p: &nn::Path, cfg: &PolicyConfig, levels: usize) -> Self {
        let k = &cfg.knowledge;
        let per_level = cfg.vae.latent_dim
            + if cfg.routing.uses_relation() {
                cfg.vae.latent_dim
            } else {
                0
            }
            + if cfg.routing.uses_semantic() {
                k.embed_dim
            } else {
                0
            };
        let n_levels = levels as i64;
        let levels = (0..levels)
            .map(|i| Level {
                table: nn::embedding(
                    p / format!("embed{i}"),
                    k.max_components,
                    k.embed_dim,
                    Default::default(),
                ),
            })
            .collect();
        let proj = nn::linear(
            p / "proj",
            per_level * n_levels,
            cfg.width,
            Default::default(),
        );
        KnowledgeEmbedding {
            levels,
            proj,
            top_k: k.top_k,
            routing: cfg.routing,
        }
    }

    /// The embedding of every component of `prior` at level `level`, `[K, E]`: row k is
    /// `Embed(slot_k)`, the table row component k holds ([`KnowledgePrior::slots`]; row k when
    /// the prior has no slots). A component keeps its vector while it keeps its slot, however
    /// the knowledge space reorders its components.
    pub fn component_embeddings(&self, level: usize, prior: &dyn KnowledgePrior) -> Tensor {
        let rows = match prior.slots() {
            Some(s) => s.shallow_clone(),
            None => Tensor::arange(
                prior.num_components(),
                (Kind::Int64, prior.means().device()),
            ),
        };
        self.levels[level].table.forward(&rows)
    }

    /// f_S for one level: the top-k responsibilities weighting the embeddings of their
    /// components' slots.
    fn semantic(&self, level: usize, p: &Tensor, prior: &dyn KnowledgePrior) -> Tensor {
        let k = self.top_k.min(p.size()[1]);
        let (vals, idx) = p.topk(k, -1, true, true);
        let idx = match prior.slots() {
            Some(s) => s.index_select(0, &idx.flatten(0, -1)).view_as(&idx),
            None => idx,
        };
        let emb = self.levels[level].table.forward(&idx); // [B, k, E]
        (emb * vals.unsqueeze(-1)).sum_dim_intlist(1, false, Kind::Float)
    }

    /// f_know = [z || f_R || f_S] for one level (parts dropped per the routing ablation).
    pub fn features(&self, level: usize, z: &Tensor, prior: &dyn KnowledgePrior) -> Tensor {
        let p = prior.responsibilities(z);
        let mut parts = vec![z.shallow_clone()];
        if self.routing.uses_relation() {
            parts.push(relation_embedding(z, &p, prior));
        }
        if self.routing.uses_semantic() {
            parts.push(self.semantic(level, &p, prior));
        }
        Tensor::cat(&parts, -1)
    }

    /// e_know `[B, width]` from one (z, prior) pair per level.
    pub fn forward(&self, levels: &[(&Tensor, &dyn KnowledgePrior)]) -> Tensor {
        let f: Vec<Tensor> = levels
            .iter()
            .enumerate()
            .map(|(i, (z, prior))| self.features(i, z, *prior))
            .collect();
        self.proj.forward(&Tensor::cat(&f, -1))
    }
}
