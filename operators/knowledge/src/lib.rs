//! Stellar's knowledge space (paper Sections 3.2-3.3, Appendix B): a Dirichlet-process mixture
//! (T-Stellar) or hierarchical DP topic model (TS-Stellar) over task latents, fitted by memoized
//! variational Bayes with birth, merge and delete moves, following bnpy's conventions exactly.
//!
//! Pure ndarray: no torch, no timely. The dataflow operator lives in `stellar-memovb`.
//!
//! Layout, in the order Algorithm 1 runs: [`obs`] (Normal-Gamma / Normal-Wishart components),
//! [`dp`] (sticks, `L_alloc`), [`vb`] (local step, global step, ELBO, full-batch VB),
//! [`summary`] (sufficient statistics), [`memo`] and its moves (memoVB, birth / merge /
//! delete / reorder, warm start), [`slots`] (component ids and the policy's table rows), [`hdp`] (TS-Stellar), [`policy`] and [`snapshot`] (what the
//! policy reads), [`io`], [`report`] and [`fit`] (files and the `stellar knowledge` command).
//!
//! # Examples
//!
//! ```
//! use ndarray::Array2;
//! use rand::SeedableRng;
//! use rand_distr::{Distribution, Normal};
//! use stellar_knowledge::{KnowledgeConfig, KnowledgeIndex, MemoVb};
//!
//! // Two well-separated Gaussian blobs of 40 latents in 2-D.
//! let mut rng = rand::rngs::StdRng::seed_from_u64(0);
//! let noise = Normal::new(0.0, 0.3).expect("sd > 0");
//! let x = Array2::from_shape_fn((80, 2), |(i, _)| {
//!     let centre = if i < 40 { 0.0 } else { 6.0 };
//!     centre + noise.sample(&mut rng)
//! });
//! let fit = MemoVb::fit(KnowledgeConfig::default(), x.view())?;
//! assert_eq!(fit.k(), 2);
//! let snapshot = fit.snapshot().expect("fitted");
//! let index = KnowledgeIndex::new(&snapshot)?;
//! let p = index.responsibilities(x.view())?;
//! assert!(p[[0, 0]] > 0.99 || p[[0, 1]] > 0.99);
//! # Ok::<(), stellar_knowledge::Error>(())
//! ```

#![forbid(missing_docs)]

pub mod config;
pub mod dp;
pub mod error;
pub mod fit;
pub mod hdp;
pub mod io;
pub mod kmeans;
pub mod memo;
mod moves;
pub mod obs;
pub mod policy;
pub mod report;
pub mod skills;
pub mod slots;
pub mod snapshot;
pub mod space;
pub mod special;
pub mod state;
pub mod summary;
pub mod vb;

pub use config::{KnowledgeConfig, ModelKind, ObsKind, RefineScope, SweepScope};
pub use error::{Error, Result};
pub use fit::{FitMode, fit_latents};
pub use io::{LatentFormat, Latents, read_latents};
pub use memo::{LapReport, MemoVb};
pub use obs::Prior;
pub use policy::{KnowledgeIndex, KnowledgeTerms};
pub use report::FitReport;
pub use skills::{SkillKnowledge, SkillState};
pub use slots::ComponentSlots;
pub use snapshot::KnowledgeSnapshot;
pub use space::{KnowledgeRound, KnowledgeSpace, SpaceKind};
pub use state::{MemoVbState, STATE_FORMAT};
pub use summary::Summary;
pub use vb::{DpmmModel, ElboTerms, IterRecord};
