//! Special functions: ln Gamma and digamma for positive arguments, accurate to ~1e-15 relative.
//!
//! Both shift the argument up with the recurrences `lnG(x) = lnG(x + 1) - ln x` and
//! `psi(x) = psi(x + 1) - 1 / x` until `x >= 10`, then use the asymptotic (Stirling / Bernoulli)
//! series, whose truncation error there is below 1e-17. bnpy uses scipy's `gammaln` / `digamma`
//! (Cephes), which are accurate to the same order, so ELBO terms agree to ~1e-14.

/// ln(2 pi).
pub const LN_2PI: f64 = 1.837_877_066_409_345_3;
/// ln(2).
pub const LN_2: f64 = std::f64::consts::LN_2;
/// ln(pi).
pub const LN_PI: f64 = 1.144_729_885_849_400_2;

const SHIFT_TO: f64 = 10.0;

/// Natural log of the Gamma function for `x > 0` (NaN otherwise).
pub fn ln_gamma(x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 || !x.is_finite() {
        return if x == f64::INFINITY {
            f64::INFINITY
        } else {
            f64::NAN
        };
    }
    // Accumulate the shift as a product (kept in range by taking its log every few steps).
    let mut z = x;
    let mut prod = 1.0_f64;
    let mut ln_shift = 0.0_f64;
    while z < SHIFT_TO {
        prod *= z;
        z += 1.0;
        if prod > 1e200 {
            ln_shift += prod.ln();
            prod = 1.0;
        }
    }
    ln_shift += prod.ln();
    // Stirling series: (z - 1/2) ln z - z + ln(2 pi)/2 + sum B_2k / (2k (2k-1) z^(2k-1)).
    let zi = 1.0 / z;
    let zi2 = zi * zi;
    let series = zi
        * (1.0 / 12.0
            + zi2
                * (-1.0 / 360.0
                    + zi2
                        * (1.0 / 1260.0
                            + zi2
                                * (-1.0 / 1680.0
                                    + zi2
                                        * (1.0 / 1188.0
                                            + zi2
                                                * (-691.0 / 360_360.0
                                                    + zi2
                                                        * (1.0 / 156.0
                                                            + zi2 * (-3617.0 / 122_400.0))))))));
    (z - 0.5) * z.ln() - z + 0.5 * LN_2PI + series - ln_shift
}

/// Digamma (psi) function for `x > 0` (NaN otherwise).
pub fn digamma(x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 || !x.is_finite() {
        return if x == f64::INFINITY {
            f64::INFINITY
        } else {
            f64::NAN
        };
    }
    let mut z = x;
    let mut acc = 0.0;
    while z < SHIFT_TO {
        acc -= 1.0 / z;
        z += 1.0;
    }
    // psi(z) ~ ln z - 1/(2z) - sum B_2k / (2k z^2k).
    let zi2 = 1.0 / (z * z);
    let series = zi2
        * (1.0 / 12.0
            - zi2
                * (1.0 / 120.0
                    - zi2
                        * (1.0 / 252.0
                            - zi2
                                * (1.0 / 240.0
                                    - zi2
                                        * (1.0 / 132.0
                                            - zi2 * (691.0 / 32_760.0 - zi2 * (1.0 / 12.0)))))));
    acc + z.ln() - 0.5 / z - series
}

/// Trigamma `psi'(x)` for `x > 0` (NaN otherwise): the recurrence `psi'(x) = psi'(x + 1) + 1/x^2`
/// up to `x >= 10`, then `psi'(z) ~ 1/z + 1/(2z^2) + sum B_2k / z^(2k+1)` (scipy's
/// `polygamma(1, x)`, which bnpy's stick optimiser uses for its gradient).
pub fn trigamma(x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 || !x.is_finite() {
        return if x == f64::INFINITY { 0.0 } else { f64::NAN };
    }
    let mut z = x;
    let mut acc = 0.0;
    while z < SHIFT_TO {
        acc += 1.0 / (z * z);
        z += 1.0;
    }
    let zi = 1.0 / z;
    let zi2 = zi * zi;
    let series = zi
        + 0.5 * zi2
        + zi * zi2
            * (1.0 / 6.0
                - zi2
                    * (1.0 / 30.0
                        - zi2
                            * (1.0 / 42.0
                                - zi2
                                    * (1.0 / 30.0 - zi2 * (5.0 / 66.0 - zi2 * (691.0 / 2730.0))))));
    acc + series
}

/// `c_B(a, b) = lnG(a + b) - lnG(a) - lnG(b)`, the log normaliser of Beta(a, b) (bnpy's `c_Beta`).
pub fn c_beta(a: f64, b: f64) -> f64 {
    ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs().max(1e-300)
    }

    #[test]
    fn ln_gamma_known_values() {
        // Gamma(n) = (n-1)! and Gamma(1/2) = sqrt(pi).
        let mut fact = 1.0_f64;
        for n in 1..30 {
            if n > 1 {
                fact *= (n - 1) as f64;
            }
            let want = fact.ln();
            let got = ln_gamma(n as f64);
            assert!(
                (got - want).abs() <= 1e-14 * want.abs().max(1.0),
                "n={n} got={got} want={want}"
            );
        }
        assert!(rel(ln_gamma(0.5), 0.5 * LN_PI) < 1e-14);
        assert!(rel(ln_gamma(1e-3), 6.907_178_885_383_854) < 1e-14);
        assert!(rel(ln_gamma(150.5), 602.513_954_870_585_5) < 1e-14);
    }

    #[test]
    fn digamma_known_values() {
        let euler = 0.577_215_664_901_532_9;
        assert!(rel(digamma(1.0), -euler) < 1e-14);
        assert!(rel(digamma(0.5), -euler - 2.0 * LN_2) < 1e-14);
        // psi(n) = H_{n-1} - gamma.
        let mut h = 0.0;
        for n in 1..40 {
            if n > 1 {
                h += 1.0 / (n - 1) as f64;
            }
            assert!((digamma(n as f64) - (h - euler)).abs() < 1e-14 * (h - euler).abs().max(1.0));
        }
        // Derivative check of ln_gamma at non-integers.
        for &x in &[0.3, 1.7, 4.25, 9.99, 33.3] {
            let e = 1e-5;
            let fd = (ln_gamma(x + e) - ln_gamma(x - e)) / (2.0 * e);
            assert!((fd - digamma(x)).abs() < 1e-8, "x={x}");
        }
    }

    #[test]
    fn trigamma_known_values() {
        // psi'(1) = pi^2 / 6, psi'(1/2) = pi^2 / 2, and the derivative of digamma elsewhere.
        let pi2 = std::f64::consts::PI * std::f64::consts::PI;
        assert!(rel(trigamma(1.0), pi2 / 6.0) < 1e-14);
        assert!(rel(trigamma(0.5), pi2 / 2.0) < 1e-14);
        for &x in &[0.01_f64, 0.3, 1.7, 4.25, 9.99, 10.5, 33.3, 1e4] {
            let e = 1e-4 * x;
            let fd = (digamma(x + e) - digamma(x - e)) / (2.0 * e);
            assert!(
                rel(trigamma(x), fd) < 1e-7,
                "x={x}: {} vs {fd}",
                trigamma(x)
            );
        }
    }

    #[test]
    fn non_positive_is_nan() {
        assert!(ln_gamma(0.0).is_nan());
        assert!(digamma(-1.0).is_nan());
    }
}
