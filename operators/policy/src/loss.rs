//! L_total (paper Appendix C, "Training Losses") and the per-term record returned with it.

use tch::Tensor;

use crate::config::LossWeights;

/// The value of every term of one loss evaluation (host floats, for logging).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossDict {
    /// L_total.
    pub total: f64,
    /// Score matching L_SM.
    pub sm: f64,
    /// Load balancing L_bal (1 for uniform routing).
    pub bal: f64,
    /// Language reconstruction L_recon^lang.
    pub recon_lang: f64,
    /// Observation reconstruction L_recon^obs.
    pub recon_obs: f64,
    /// Knowledge-space KL L_KL.
    pub kl: f64,
}

/// The scalar terms of one evaluation, still on the graph.
#[derive(Debug)]
pub struct LossTerms {
    /// L_SM.
    pub sm: Tensor,
    /// L_bal.
    pub bal: Tensor,
    /// L_recon^lang.
    pub recon_lang: Tensor,
    /// L_recon^obs.
    pub recon_obs: Tensor,
    /// L_KL.
    pub kl: Tensor,
}

/// L_total = beta_lang L_recon^lang + beta_obs L_recon^obs + beta_kl L_KL + L_SM + beta_bal L_bal.
///
/// One backward pass of L_total realises both update rules of Algorithm 2: the action head's
/// parameters omega appear in neither reconstruction nor KL, so grad_omega L_total equals
/// grad_omega (L_SM + beta_bal L_bal), while the VAE's phi, psi get grad of all of L_total,
/// including L_SM through z -> e_know. e_know is therefore *not* detached: detaching it would
/// drop the grad_phi L_SM that Algorithm 2 keeps, and two optimisers would only repeat the
/// same gradients. (Parameter groups still separate VAE and head for learning rates, see
/// [`crate::policy::GROUP_LATENT`].)
pub fn total_loss(t: &LossTerms, w: &LossWeights) -> (Tensor, LossDict) {
    let total = &t.recon_lang * w.beta_lang
        + &t.recon_obs * w.beta_obs
        + &t.kl * w.beta_kl
        + &t.sm
        + &t.bal * w.beta_bal;
    let f = |x: &Tensor| x.double_value(&[]);
    let dict = LossDict {
        total: f(&total),
        sm: f(&t.sm),
        bal: f(&t.bal),
        recon_lang: f(&t.recon_lang),
        recon_obs: f(&t.recon_obs),
        kl: f(&t.kl),
    };
    (total, dict)
}
