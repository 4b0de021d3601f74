//! Stellar's policy networks in tch (paper Section 3.4, Appendix C): a frozen text encoder,
//! FiLM-ResNet vision tokens, the task-centric VAE (T-Stellar) or hierarchical task/skill VAE
//! (TS-Stellar) regularised by a knowledge-space prior, the knowledge token, and the
//! knowledge-routed MoE diffusion transformer with EDM preconditioning and DDIM sampling.
//!
//! Free of timely: plain tch modules with a forward and a loss; one code path on CPU and CUDA
//! (the device comes from [`PolicyConfig::device`]).

// ---- modules, bottom-up ----
pub mod checkpoint;
pub mod config;
pub mod edm;
pub mod ema;
pub mod error;
pub mod knowledge_embed;
pub mod loss;
pub mod mlp;
pub mod moe;
pub mod normalize;
pub mod policy;
pub mod posenc;
pub mod prior;
pub mod text;
pub mod transformer;
pub mod vae;
pub mod vision;

// ---- the public face ----
pub use config::{
    CameraConfig, CameraKind, DataSpec, DeviceSpec, NetworkConfig, PolicyConfig, RoutingAblation,
    Variant,
};
pub use error::{Error, Result};
pub use loss::LossDict;
pub use policy::{
    Batch, GROUP_HEAD, GROUP_LATENT, Observation, Policy, RoutingSensitivity, StellarPolicy,
};
pub use prior::{KnowledgePrior, KnowledgeSnapshotTensors};
pub use text::{CachedTextEncoder, MiniLm, TextEncoder};

/// Dependency crates, re-exported so users get the same versions.
pub mod external {
    pub use tch;
}
