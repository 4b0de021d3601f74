//! Rerun sink for Stellar: a continual run as a Rerun recording.
//!
//! Entity paths (see [`entity`]) on two timelines, `step` (global training step) and `task`
//! (stage index): training losses `train/loss/*` and `knowledge/num_components`; the knowledge
//! space as `knowledge/latents` (Points3D: the latents' PCA, coloured by component, labelled by
//! task through a static annotation context) and `knowledge/components` (Ellipsoids3D at
//! 2 sigma); `experts/usage/<task>` (bar charts of mean routing weights);
//! `actions/<task>/{predicted,demonstrated}` (line strips); `eval/success_matrix` (tensor) and
//! `eval/success/<task>`. To an `.rrd` file or live to a viewer over gRPC ([`SinkTarget`]).
//!
//! A deployment (`stellar deploy`) logs on the `tick` timeline: `deploy/command/<joint>`,
//! `deploy/state/<name>`, `deploy/knowledge_component` and `deploy/events` ([`deploy`]).
//!
//! [`cli`] drives the real `rerun` tool (verify, read back, headless receiver) for tests.
//!
//! It takes plain data (slices, [`KnowledgeSnapshot`](stellar_knowledge::KnowledgeSnapshot),
//! [`SuccessMatrix`](stellar_report::SuccessMatrix)): no torch, no timely.

pub mod blueprint;
pub mod cli;
pub mod deploy;
pub mod ellipsoid;
pub mod entity;
pub mod error;
pub mod knowledge;
pub mod linalg;
pub mod palette;
pub mod pca;
pub mod sink;
pub mod target;

pub use ellipsoid::Ellipsoid;
pub use error::{Error, Result};
pub use knowledge::{KnowledgeFrame, knowledge_frame};
pub use pca::Projection;
pub use sink::{At, N_SIGMA, RerunSink};
pub use target::{DEFAULT_VIEWER_URL, SinkTarget};
