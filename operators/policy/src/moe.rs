//! The knowledge-routed mixture of experts (paper Eq. "MoE", after MoDE): SwiGLU experts, a
//! router over f_ro = [e_know || e_lang || e_noise] that picks the experts of a whole sample
//! (all its tokens), top-k renormalised (sampled without replacement while training,
//! deterministic at evaluation), and the Switch load-balancing loss N_e sum_i P_i f_i.

use tch::{Kind, Tensor, nn, nn::Module};

use crate::config::PolicyConfig;
use crate::mlp::Mlp;

/// The router's decision for a batch.
#[derive(Debug)]
pub struct Routing {
    /// Softmax router probabilities `[B, E]`.
    pub probs: Tensor,
    /// Chosen experts `[B, k]`.
    pub indices: Tensor,
    /// Gates `[B, E]`: the chosen experts' probabilities renormalised to sum to one, zero elsewhere.
    pub gates: Tensor,
}

/// Top-k selection from router logits `[B, E]`: sampled in training, the k largest otherwise.
pub fn route(logits: &Tensor, top_k: i64, train: bool) -> Routing {
    let probs = logits.softmax(-1, Kind::Float);
    let indices = if train {
        tch::no_grad(|| probs.multinomial(top_k, false))
    } else {
        probs.topk(top_k, -1, true, true).1
    };
    let chosen = probs.gather(1, &indices, false);
    let chosen = &chosen / chosen.sum_dim_intlist(-1, true, Kind::Float);
    let gates = probs.zeros_like().scatter(1, &indices, &chosen);
    Routing {
        probs,
        indices,
        gates,
    }
}

/// Switch Transformer load balancing, N_e sum_i P_i f_i: P_i the mean router probability of
/// expert i, f_i the fraction of the B*k dispatches that went to i (no gradient through f).
/// Equals 1 for perfectly uniform routing.
pub fn load_balancing_loss(r: &Routing) -> Tensor {
    let e = r.probs.size()[1];
    let p = r.probs.mean_dim(0, false, Kind::Float);
    let f = tch::no_grad(|| {
        r.indices
            .one_hot(e)
            .to_kind(Kind::Float)
            .sum_dim_intlist(1, false, Kind::Float)
            .mean_dim(0, false, Kind::Float)
    }) / r.indices.size()[1] as f64;
    (p * f).sum(Kind::Float) * e as f64
}

/// The router MLP of one block.
#[derive(Debug)]
pub struct Router {
    mlp: Mlp,
    top_k: i64,
}

impl Router {
    /// `input` is the size of f_ro. Sub-path `p / "mlp"`.
    pub fn new(p: &nn::Path, cfg: &PolicyConfig, input: i64) -> Self {
        let m = &cfg.moe;
        Router {
            mlp: Mlp::new(
                &(p / "mlp"),
                input,
                m.router_hidden,
                m.experts,
                m.router_hidden_layers,
            ),
            top_k: m.top_k,
        }
    }

    /// Routes each sample given its routing features `[B, input]`.
    pub fn forward(&self, f_ro: &Tensor, train: bool) -> Routing {
        route(&self.mlp.forward(f_ro), self.top_k, train)
    }
}

/// A SwiGLU feed-forward expert: w2(silu(w1 x) * w3 x).
#[derive(Debug)]
pub struct SwiGlu {
    w1: nn::Linear,
    w3: nn::Linear,
    w2: nn::Linear,
    dropout: f64,
}

impl SwiGlu {
    /// Sub-paths `w1`, `w3` (width -> hidden), `w2` (hidden -> width).
    pub fn new(p: &nn::Path, width: i64, hidden: i64, dropout: f64) -> Self {
        let c = nn::LinearConfig {
            bias: false,
            ..Default::default()
        };
        SwiGlu {
            w1: nn::linear(p / "w1", width, hidden, c),
            w3: nn::linear(p / "w3", width, hidden, c),
            w2: nn::linear(p / "w2", hidden, width, c),
            dropout,
        }
    }

    /// Applies the expert to `[.., width]`.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let h = self.w1.forward(x).silu() * self.w3.forward(x);
        self.w2.forward(&h.dropout(self.dropout, train))
    }
}

/// The MoE feed-forward of one block.
#[derive(Debug)]
pub struct MoeFeedForward {
    experts: Vec<SwiGlu>,
}

impl MoeFeedForward {
    /// Sub-paths `p / "expert{i}"`.
    pub fn new(p: &nn::Path, cfg: &PolicyConfig) -> Self {
        let t = &cfg.transformer;
        let experts = (0..cfg.moe.experts)
            .map(|i| {
                SwiGlu::new(
                    &(p / format!("expert{i}")),
                    cfg.width,
                    t.mlp_hidden,
                    t.mlp_dropout,
                )
            })
            .collect();
        MoeFeedForward { experts }
    }

    /// sum_i gate_i Expert_i(x) for `x [B, T, W]`; each expert only runs on the samples routed
    /// to it.
    pub fn forward_t(&self, x: &Tensor, routing: &Routing, train: bool) -> Tensor {
        let mut out = x.zeros_like();
        let chosen = routing
            .indices
            .one_hot(self.experts.len() as i64)
            .sum_dim_intlist(1, false, Kind::Int64); // [B, E]
        for (e, expert) in self.experts.iter().enumerate() {
            let sel = chosen.select(1, e as i64).nonzero().squeeze_dim(-1);
            if sel.size()[0] == 0 {
                continue;
            }
            let gate = routing
                .gates
                .select(1, e as i64)
                .index_select(0, &sel)
                .view([-1, 1, 1]);
            let y = expert.forward_t(&x.index_select(0, &sel), train) * gate;
            out = out.index_add(0, &sel, &y);
        }
        out
    }
}
