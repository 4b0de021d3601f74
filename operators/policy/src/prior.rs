//! The knowledge space as the policy sees it: a diagonal-Gaussian mixture over the latent
//! space giving responsibilities p_k = p(k | z) (paper Appendix B, Eq. "membership
//! probability"), component means and variances. [`KnowledgePrior`] is the interface;
//! [`KnowledgeSnapshotTensors`] is the concrete snapshot the pipeline fills from the
//! knowledge-space operator; [`KnowledgeSnapshotTensors::standard_normal`] is the "w/o KS" prior.
//! A prior may say which row of the policy's knowledge-embedding table each component holds
//! ([`KnowledgePrior::slots`]), so the embedding follows the component, not its position.

use tch::{Device, Kind, Tensor};

use crate::error::{Error, Result};

/// A mixture prior over the latent space.
pub trait KnowledgePrior: Send + std::fmt::Debug {
    /// Latent dimension D.
    fn latent_dim(&self) -> i64;
    /// Number of components K.
    fn num_components(&self) -> i64;
    /// Component means, `[K, D]`.
    fn means(&self) -> &Tensor;
    /// Component diagonal variances, `[K, D]`, all positive.
    fn variances(&self) -> &Tensor;
    /// Posterior responsibilities p_k(z) for a batch of latents `[B, D]`, `[B, K]`, rows summing
    /// to one. They are assignments of the knowledge space, so no gradient flows through them.
    fn responsibilities(&self, z: &Tensor) -> Tensor;
    /// The row of the policy's knowledge-embedding table each component holds, `[K]` int64
    /// (its slot, which follows the component through the knowledge space's reorders, merges
    /// and births; `stellar_knowledge::slots`). None: component k holds row k.
    fn slots(&self) -> Option<&Tensor> {
        None
    }
}

/// Weights, means and diagonal variances of a mixture, as tensors on one device.
#[derive(Debug)]
pub struct KnowledgeSnapshotTensors {
    log_weights: Tensor,
    means: Tensor,
    variances: Tensor,
    slots: Option<Tensor>,
}

impl KnowledgeSnapshotTensors {
    /// From row-major host data: `weights[K]` (non-negative, not all zero; normalised here),
    /// `means[K*D]`, `variances[K*D]` (positive).
    pub fn new(
        weights: &[f64],
        means: &[f64],
        variances: &[f64],
        latent_dim: i64,
        device: Device,
    ) -> Result<Self> {
        let k = weights.len();
        let d = usize::try_from(latent_dim)
            .map_err(|_| Error::Prior(format!("latent_dim {latent_dim} < 0")))?;
        if k == 0 || d == 0 {
            return Err(Error::Prior(format!(
                "needs at least one component and latent_dim > 0, got K={k}, D={d}"
            )));
        }
        if means.len() != k * d || variances.len() != k * d {
            return Err(Error::Prior(format!(
                "K={k}, D={d} needs {} means and variances, got {} and {}",
                k * d,
                means.len(),
                variances.len()
            )));
        }
        if let Some((i, w)) = weights
            .iter()
            .enumerate()
            .find(|(_, w)| !(w.is_finite() && **w >= 0.0))
        {
            return Err(Error::Prior(format!(
                "weights[{i}] = {w} must be finite and >= 0"
            )));
        }
        let total: f64 = weights.iter().sum();
        if total <= 0.0 {
            return Err(Error::Prior("weights sum to zero".into()));
        }
        if let Some((i, v)) = variances
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v > 0.0))
        {
            return Err(Error::Prior(format!(
                "variances[{i}] = {v} must be finite and > 0"
            )));
        }
        if let Some((i, m)) = means.iter().enumerate().find(|(_, m)| !m.is_finite()) {
            return Err(Error::Prior(format!("means[{i}] = {m} must be finite")));
        }
        let to = |v: &[f64], shape: &[i64]| {
            Tensor::from_slice(v)
                .to_kind(Kind::Float)
                .reshape(shape)
                .to_device(device)
        };
        let w: Vec<f64> = weights.iter().map(|w| (w / total).ln()).collect();
        Ok(KnowledgeSnapshotTensors {
            log_weights: to(&w, &[k as i64]),
            means: to(means, &[k as i64, latent_dim]),
            variances: to(variances, &[k as i64, latent_dim]),
            slots: None,
        })
    }

    /// The same prior with component k holding row `slots[k]` of the embedding table (K
    /// distinct non-negative rows; `stellar_knowledge::KnowledgeSnapshot::slots`).
    pub fn with_slots(mut self, slots: &[i64]) -> Result<Self> {
        let k = self.means.size()[0] as usize;
        if slots.len() != k {
            return Err(Error::Prior(format!(
                "{} slots for {k} components",
                slots.len()
            )));
        }
        let mut sorted = slots.to_vec();
        sorted.sort_unstable();
        if sorted.first().is_some_and(|&s| s < 0) || sorted.windows(2).any(|w| w[0] == w[1]) {
            return Err(Error::Prior(format!(
                "slots {slots:?} must be distinct and >= 0"
            )));
        }
        self.slots = Some(Tensor::from_slice(slots).to_device(self.means.device()));
        Ok(self)
    }

    /// The single-component N(0, I) prior of the "w/o KS" ablation.
    pub fn standard_normal(latent_dim: i64, device: Device) -> Result<Self> {
        let d = usize::try_from(latent_dim)
            .map_err(|_| Error::Prior(format!("latent_dim {latent_dim} < 0")))?;
        Self::new(&[1.0], &vec![0.0; d], &vec![1.0; d], latent_dim, device)
    }

    /// Normalised log mixture weights `[K]`.
    pub fn log_weights(&self) -> &Tensor {
        &self.log_weights
    }
}

impl KnowledgePrior for KnowledgeSnapshotTensors {
    fn latent_dim(&self) -> i64 {
        self.means.size()[1]
    }
    fn num_components(&self) -> i64 {
        self.means.size()[0]
    }
    fn means(&self) -> &Tensor {
        &self.means
    }
    fn variances(&self) -> &Tensor {
        &self.variances
    }
    fn slots(&self) -> Option<&Tensor> {
        self.slots.as_ref()
    }
    fn responsibilities(&self, z: &Tensor) -> Tensor {
        tch::no_grad(|| {
            // log pi_k + log N(z | mu_k, diag var_k), normalised with a log-sum-exp.
            let diff = z.detach().unsqueeze(1) - self.means.unsqueeze(0); // [B, K, D]
            let maha = (diff.square() / self.variances.unsqueeze(0)).sum_dim_intlist(
                -1,
                false,
                Kind::Float,
            );
            let log_det = self.variances.log().sum_dim_intlist(-1, false, Kind::Float); // [K]
            let d = self.latent_dim() as f64;
            let log_n =
                (maha + log_det.unsqueeze(0) + d * (2.0 * std::f64::consts::PI).ln()) * -0.5;
            (log_n + self.log_weights.unsqueeze(0)).softmax(-1, Kind::Float)
        })
    }
}

/// Checks that a prior fits a latent of size `latent_dim` and a component table of `max_k` rows.
pub fn check_prior(
    prior: &dyn KnowledgePrior,
    latent_dim: i64,
    max_k: i64,
    device: Device,
) -> Result<()> {
    if prior.latent_dim() != latent_dim {
        return Err(Error::Prior(format!(
            "latent_dim {} != vae.latent_dim {latent_dim}",
            prior.latent_dim()
        )));
    }
    if prior.num_components() > max_k {
        return Err(Error::Prior(format!(
            "{} components exceed knowledge.max_components {max_k}",
            prior.num_components()
        )));
    }
    if let Some(slots) = prior.slots() {
        let top = slots.max().int64_value(&[]);
        if top >= max_k {
            return Err(Error::Prior(format!(
                "slot {top} is outside knowledge.max_components {max_k}"
            )));
        }
    }
    if prior.means().device() != device {
        return Err(Error::Prior(format!(
            "prior on {:?}, policy on {device:?}",
            prior.means().device()
        )));
    }
    Ok(())
}

/// sum_k p_k KL(N(mu, diag exp(logvar)) || N(mu_k, diag var_k)) per sample, `[B]`
/// (T-Stellar's L_KL_j = sum_k p_jk L_KL_jk). `p` is `[B, K]`.
pub fn mixture_kl(mu: &Tensor, logvar: &Tensor, p: &Tensor, prior: &dyn KnowledgePrior) -> Tensor {
    let m = prior.means().unsqueeze(0); // [1, K, D]
    let v = prior.variances().unsqueeze(0);
    let mu = mu.unsqueeze(1); // [B, 1, D]
    let lv = logvar.unsqueeze(1);
    // KL of diagonal Gaussians: 0.5 sum_d [ln v_k - logvar + (exp(logvar) + (mu - m_k)^2) / v_k - 1].
    let kl = ((v.log() - &lv) + (lv.exp() + (mu - m).square()) / v - 1.0).sum_dim_intlist(
        -1,
        false,
        Kind::Float,
    ) * 0.5;
    (kl * p).sum_dim_intlist(-1, false, Kind::Float)
}
