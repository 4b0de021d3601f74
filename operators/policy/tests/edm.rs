//! EDM coefficients, training noise distribution, schedule and the DDIM sampler against
//! closed forms.

use stellar_policy::config::EdmConfig;
use stellar_policy::edm::{
    ddim_sample, exponential_schedule, loss_weight, precondition, sample_training_sigma,
};
use tch::{Device, Kind, Tensor};

#[test]
fn preconditioning_matches_closed_form() {
    let sd = 0.5f64;
    let sigmas = [1e-3, 0.05, 0.5, 1.0, 7.3, 80.0];
    let c = precondition(&Tensor::from_slice(&sigmas).to_kind(Kind::Double), sd);
    for (i, &s) in sigmas.iter().enumerate() {
        let i = i as i64;
        let r = (s * s + sd * sd).sqrt();
        let close = |t: &Tensor, want: f64| {
            (t.double_value(&[i]) - want).abs() <= 1e-12 * want.abs().max(1.0)
        };
        assert!(
            close(&c.c_skip, sd * sd / (s * s + sd * sd)),
            "c_skip at {s}"
        );
        assert!(close(&c.c_out, s * sd / r), "c_out at {s}");
        assert!(close(&c.c_in, 1.0 / r), "c_in at {s}");
        assert!(close(&c.c_noise, s.ln() / 4.0), "c_noise at {s}");
        // Unit-variance network input: c_in^2 (sd^2 + s^2) = 1.
        let id = c.c_in.double_value(&[i]).powi(2) * (sd * sd + s * s);
        assert!((id - 1.0).abs() < 1e-12, "c_in identity at {s}");
        let w = loss_weight(&Tensor::from_slice(&[s]), sd).double_value(&[0]);
        assert!(
            (w - 1.0 / (c.c_out.double_value(&[i]).powi(2))).abs() <= 1e-9 * w,
            "alpha at {s}"
        );
    }
}

#[test]
fn training_sigma_is_truncated_log_logistic() {
    tch::manual_seed(0);
    let cfg = EdmConfig::paper();
    let n = 200_000;
    let s = sample_training_sigma(n, &cfg, Device::Cpu).to_kind(Kind::Double);
    assert!(s.min().double_value(&[]) >= 1e-3 && s.max().double_value(&[]) <= 80.0);
    let ls = s.log();
    // Quantiles of logistic(loc, scale): loc + scale ln(q / (1 - q)); truncation at
    // [ln 1e-3, ln 80] moves them by < 1e-4 here.
    let sorted = ls.sort(0, false).0;
    for q in [0.1f64, 0.25, 0.5, 0.75, 0.9] {
        let emp = sorted.double_value(&[((n as f64) * q) as i64]);
        let want = 0.5f64.ln() + 0.5 * (q / (1.0 - q)).ln();
        assert!((emp - want).abs() < 0.02, "quantile {q}: {emp} vs {want}");
    }
}

#[test]
fn exponential_schedule_endpoints_and_ratio() {
    let s = exponential_schedule(10, 1e-3, 80.0);
    assert_eq!(s.len(), 10);
    assert!((s[0] - 80.0).abs() < 1e-9 && (s[9] - 1e-3).abs() < 1e-12);
    let r = s[1] / s[0];
    for w in s.windows(2) {
        assert!((w[1] / w[0] - r).abs() < 1e-9);
    }
    assert!((r - (1e-3f64 / 80.0).powf(1.0 / 9.0)).abs() < 1e-12);
}

/// Data ~ N(m, v) per coordinate: the ideal denoiser is D(x, s) = m + v / (v + s^2) (x - m).
fn gaussian_denoiser(m: f64, v: f64) -> impl FnMut(&Tensor, f64) -> Tensor {
    move |x: &Tensor, s: f64| (x - m) * (v / (v + s * s)) + m
}

#[test]
fn ddim_on_gaussian_data_matches_the_discrete_closed_form() {
    let (m, v) = (0.3f64, 0.2f64 * 0.2);
    let sigmas = exponential_schedule(10, 1e-3, 80.0);
    let x0 = Tensor::from_slice(&[-1.0f64, 0.0, 2.5]) * 80.0;
    let out = ddim_sample(x0.copy(), &sigmas, gaussian_denoiser(m, v));
    // x_{i+1} - m = (x_i - m) (v + s_i s_{i+1}) / (v + s_i^2); the last step returns D.
    let mut factor = 1.0;
    for w in sigmas.windows(2) {
        factor *= (v + w[0] * w[1]) / (v + w[0] * w[0]);
    }
    let last = sigmas[sigmas.len() - 1];
    factor *= v / (v + last * last);
    let want = (&x0 - m) * factor + m;
    assert!((out - want).abs().max().double_value(&[]) < 1e-12);
}

#[test]
fn ddim_with_many_steps_transports_noise_to_the_data_distribution() {
    // The probability-flow ODE maps N(m, v + s_max^2) onto N(m, v): with fine steps the
    // sampled standard deviation approaches sqrt(v) (exactly sqrt(v + s_min^2) s_min-ODE end).
    tch::manual_seed(1);
    let (m, v) = (-0.4f64, 0.25f64 * 0.25);
    let sigmas = exponential_schedule(2000, 1e-3, 80.0);
    let x0 = Tensor::randn([100_000], (Kind::Double, Device::Cpu)) * (80.0f64 * 80.0 + v).sqrt();
    let out = ddim_sample(x0, &sigmas, gaussian_denoiser(m, v));
    let (mean, std) = (
        out.mean(Kind::Double).double_value(&[]),
        out.std(true).double_value(&[]),
    );
    assert!((mean - m).abs() < 0.01, "mean {mean}");
    assert!(
        (std / v.sqrt() - 1.0).abs() < 0.02,
        "std {std} vs {}",
        v.sqrt()
    );
}
