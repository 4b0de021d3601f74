//! EDM diffusion (Karras et al. 2022, "Elucidating the Design Space of Diffusion-Based
//! Generative Models"), as MoDE uses it: preconditioning, the truncated log-logistic training
//! noise, the exponential sampling schedule and the deterministic DDIM sampler.

use tch::{Kind, Tensor};

use crate::config::EdmConfig;

/// The four preconditioning coefficients for a tensor of noise levels (any shape).
#[derive(Debug)]
pub struct Precond {
    /// c_skip = sd^2 / (s^2 + sd^2).
    pub c_skip: Tensor,
    /// c_out = s sd / sqrt(s^2 + sd^2).
    pub c_out: Tensor,
    /// c_in = 1 / sqrt(s^2 + sd^2).
    pub c_in: Tensor,
    /// c_noise = ln(s) / 4.
    pub c_noise: Tensor,
}

/// EDM preconditioning coefficients (EDM Table 1).
pub fn precondition(sigma: &Tensor, sigma_data: f64) -> Precond {
    let sd2 = sigma_data * sigma_data;
    let s2 = sigma * sigma;
    let denom = &s2 + sd2;
    Precond {
        c_skip: denom.reciprocal() * sd2,
        c_out: sigma * sigma_data / denom.sqrt(),
        c_in: denom.rsqrt(),
        c_noise: sigma.log() / 4.0,
    }
}

/// Draws `n` training noise levels: ln(sigma) ~ logistic(loc, scale) truncated so that
/// sigma lies in [sigma_min, sigma_max], by inverse-CDF sampling of a uniform restricted to
/// [F(ln sigma_min), F(ln sigma_max)] (k-diffusion's `rand_log_logistic`).
pub fn sample_training_sigma(n: i64, cfg: &EdmConfig, device: tch::Device) -> Tensor {
    let cdf = |s: f64| 1.0 / (1.0 + (-(s.ln() - cfg.train_loc) / cfg.train_scale).exp());
    let (lo, hi) = (cdf(cfg.sigma_min), cdf(cfg.sigma_max));
    let u = Tensor::rand([n], (Kind::Float, device)) * (hi - lo) + lo;
    // logit(u) = ln(u / (1 - u)); clamp keeps rounding from leaving the truncation interval.
    (u.logit(None::<f64>) * cfg.train_scale + cfg.train_loc)
        .exp()
        .clamp(cfg.sigma_min, cfg.sigma_max)
}

/// The EDM loss weighting alpha(sigma) = (s^2 + sd^2) / (s sd)^2 = 1 / c_out^2.
pub fn loss_weight(sigma: &Tensor, sigma_data: f64) -> Tensor {
    (sigma * sigma + sigma_data * sigma_data) / (sigma * sigma_data).square()
}

/// `n` noise levels spaced evenly in ln(sigma) from `sigma_max` down to `sigma_min`
/// (k-diffusion's `get_sigmas_exponential` without the trailing zero).
pub fn exponential_schedule(n: i64, sigma_min: f64, sigma_max: f64) -> Vec<f64> {
    if n == 1 {
        return vec![sigma_max];
    }
    let (a, b) = (sigma_max.ln(), sigma_min.ln());
    (0..n)
        .map(|i| (a + (b - a) * i as f64 / (n - 1) as f64).exp())
        .collect()
}

/// Deterministic DDIM (eta = 0) in the EDM parameterisation: from x at sigma_i, with
/// D = denoise(x, sigma_i), x_{i+1} = D + (sigma_{i+1} / sigma_i) (x - D); the last step
/// returns D itself. `denoise(x, sigma)` gets a scalar noise level per call. `x` starts as
/// the initial noise (already scaled by sigma_max).
pub fn ddim_sample(
    x: Tensor,
    sigmas: &[f64],
    mut denoise: impl FnMut(&Tensor, f64) -> Tensor,
) -> Tensor {
    let mut x = x;
    for (i, &s) in sigmas.iter().enumerate() {
        let d = denoise(&x, s);
        match sigmas.get(i + 1) {
            Some(&next) => x = &d + (&x - &d) * (next / s),
            None => return d,
        }
    }
    x
}
