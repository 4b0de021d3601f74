//! One-call fitting of latents read from a file: what `stellar knowledge` runs.

use ndarray::Array2;

use crate::config::{KnowledgeConfig, ModelKind};
use crate::error::{Error, Result};
use crate::io::Latents;
use crate::memo::MemoVb;
use crate::obs::Prior;
use crate::report::FitReport;
use crate::vb::full_batch_vb;

/// How to fit.
#[derive(Clone, Debug)]
pub enum FitMode {
    /// memoVB over `cfg.batches` batches for up to `cfg.laps` laps (moves per `cfg.moves`).
    Memoized,
    /// `iters` full-batch VB iterations from given initial responsibilities (N x K).
    FullBatch {
        /// Iterations.
        iters: usize,
        /// Initial responsibilities.
        init_resp: Array2<f64>,
    },
}

/// Fits the configured model to the latents and returns the report.
pub fn fit_latents(cfg: &KnowledgeConfig, latents: &Latents, mode: FitMode) -> Result<FitReport> {
    cfg.validate()?;
    match cfg.model {
        ModelKind::Dpmm => fit_dpmm(cfg, latents, mode),
        ModelKind::Hdp => {
            let groups = latents
                .groups
                .as_ref()
                .ok_or_else(|| Error::config("model", "hdp needs a group column (documents)"))?;
            if !matches!(mode, FitMode::Memoized) {
                return Err(Error::config(
                    "model",
                    "full-batch iterations from --init-resp are DPMM only",
                ));
            }
            crate::hdp::fit_hdp_report(cfg, latents.x.view(), groups, &latents.group_labels)
        }
    }
}

fn fit_dpmm(cfg: &KnowledgeConfig, latents: &Latents, mode: FitMode) -> Result<FitReport> {
    let x = latents.x.view();
    match mode {
        FitMode::Memoized => {
            let m = MemoVb::fit(cfg.clone(), x)?;
            let model = m.model().ok_or_else(|| Error::input("no data"))?;
            let elbo = m.elbo().ok_or_else(|| Error::input("no data"))?;
            Ok(FitReport::from_dpmm(
                cfg,
                model,
                &m.total().n.to_vec(),
                elbo,
                m.history().to_vec(),
            ))
        }
        FitMode::FullBatch { iters, init_resp } => {
            if iters == 0 {
                return Err(Error::config("vb_iters", "must be >= 1, got 0"));
            }
            let prior = Prior::new(cfg.obs, x.ncols(), cfg.sf, cfg.kappa0);
            let (model, _, history) =
                full_batch_vb(x, init_resp.view(), &prior, cfg.gamma1, cfg.gamma0, iters)?;
            let last = history
                .last()
                .ok_or_else(|| Error::input("no iterations"))?;
            let (counts, elbo) = (last.n_k.clone(), last.elbo);
            Ok(FitReport::from_dpmm(cfg, &model, &counts, elbo, history))
        }
    }
}
