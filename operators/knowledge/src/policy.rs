//! What the policy needs from the knowledge space, fast (paper Section 3.4, Appendix B.1):
//! membership probabilities `p_k(z) ∝ pi_k N(z | mu_k, Sigma_k)`, the KL of the encoder's
//! diagonal Gaussian `q(z | x)` to every component (for `L_KL = sum_k p_k KL_k`), the relation
//! embedding `f_R = sum_k p_k |z - mu_k|` and the top-K component indices.
//!
//! [`KnowledgeIndex`] precomputes everything per component once per snapshot, so a query costs
//! O(K D) (diagonal) or O(K D^2) (full) with no allocation in the `_into` forms.

use ndarray::{Array2, ArrayView2};

use crate::config::ObsKind;
use crate::error::{Error, Result};
use crate::obs::full::{cholesky, logdet_from_chol};
use crate::snapshot::KnowledgeSnapshot;
use crate::special::LN_2PI;

/// Per-component constants of a snapshot, laid out for the query loops.
#[derive(Clone, Debug)]
pub struct KnowledgeIndex {
    k: usize,
    d: usize,
    obs: ObsKind,
    version: u64,
    /// K x D means, row-major.
    means: Vec<f64>,
    /// Diagonal: K x D inverse variances. Full: K x D*D lower Cholesky factors of Sigma_k.
    factor: Vec<f64>,
    /// Diagonal only: K x D variances.
    var: Vec<f64>,
    /// ln pi_k - D/2 ln 2pi - 1/2 ln det Sigma_k.
    log_norm: Vec<f64>,
    /// ln det Sigma_k.
    logdet: Vec<f64>,
}

/// All the knowledge terms of one batch of latents.
#[derive(Clone, Debug, PartialEq)]
pub struct KnowledgeTerms {
    /// p_k(z), B x K.
    pub p: Array2<f64>,
    /// KL(q(z|x) || N_k), B x K.
    pub kl: Array2<f64>,
    /// L_KL per latent, `sum_k p_k KL_k`, length B.
    pub l_kl: Vec<f64>,
    /// f_R, B x D.
    pub relation: Array2<f64>,
    /// Top-K component indices per latent (most probable first).
    pub top: Vec<Vec<usize>>,
}

impl KnowledgeIndex {
    /// Builds the index of a (validated) snapshot.
    pub fn new(s: &KnowledgeSnapshot) -> Result<Self> {
        s.validate()?;
        let (k, d) = (s.k, s.d);
        let means: Vec<f64> = s.means.iter().flatten().copied().collect();
        let mut factor = Vec::with_capacity(k * d * d);
        let mut var = Vec::new();
        let mut logdet = Vec::with_capacity(k);
        let obs = match (&s.covariances, s.obs) {
            (Some(_), ObsKind::Full) => ObsKind::Full,
            (None, ObsKind::Full) => {
                return Err(Error::input("snapshot: full model without covariances"));
            }
            _ => ObsKind::Diag,
        };
        for j in 0..k {
            match (obs, &s.covariances) {
                (ObsKind::Full, Some(c)) => {
                    let l = cholesky(d, ndarray::ArrayView1::from(&c[j][..]))?;
                    logdet.push(logdet_from_chol(d, l.view()));
                    factor.extend(l.iter());
                }
                _ => {
                    logdet.push(s.variances[j].iter().map(|v| v.ln()).sum());
                    factor.extend(s.variances[j].iter().map(|v| 1.0 / v));
                    var.extend(s.variances[j].iter());
                }
            }
        }
        let log_norm = (0..k)
            .map(|j| s.weights[j].ln() - 0.5 * d as f64 * LN_2PI - 0.5 * logdet[j])
            .collect();
        Ok(Self {
            k,
            d,
            obs,
            version: s.version,
            means,
            factor,
            var,
            log_norm,
            logdet,
        })
    }

    /// Number of components.
    pub fn k(&self) -> usize {
        self.k
    }

    /// Latent dimension.
    pub fn d(&self) -> usize {
        self.d
    }

    /// Version of the snapshot this index was built from.
    pub fn version(&self) -> u64 {
        self.version
    }

    fn check(&self, v: &[f64], what: &str) -> Result<()> {
        if v.len() != self.d {
            return Err(Error::input(format!(
                "{what}: length {} but D = {}",
                v.len(),
                self.d
            )));
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(Error::input(format!("{what}: non-finite value")));
        }
        Ok(())
    }

    /// Squared Mahalanobis distance of `z` to component j.
    fn mahal(&self, j: usize, z: &[f64]) -> f64 {
        let d = self.d;
        let m = &self.means[j * d..(j + 1) * d];
        match self.obs {
            ObsKind::Diag => {
                let p = &self.factor[j * d..(j + 1) * d];
                let mut q = 0.0;
                for a in 0..d {
                    let t = z[a] - m[a];
                    q += p[a] * t * t;
                }
                q
            }
            ObsKind::Full => {
                let l = &self.factor[j * d * d..(j + 1) * d * d];
                let mut y = [0.0f64; 64];
                let mut yv;
                let y: &mut [f64] = if d <= 64 {
                    &mut y[..d]
                } else {
                    yv = vec![0.0; d];
                    &mut yv
                };
                let mut q = 0.0;
                for a in 0..d {
                    let mut s = z[a] - m[a];
                    for t in 0..a {
                        s -= l[a * d + t] * y[t];
                    }
                    y[a] = s / l[a * d + a];
                    q += y[a] * y[a];
                }
                q
            }
        }
    }

    /// p_k(z) for one latent into `out` (length K).
    pub fn responsibilities_into(&self, z: &[f64], out: &mut [f64]) -> Result<()> {
        self.check(z, "latent")?;
        if out.len() != self.k {
            return Err(Error::input(format!(
                "output has length {} but K = {}",
                out.len(),
                self.k
            )));
        }
        let mut mx = f64::NEG_INFINITY;
        for (j, o) in out.iter_mut().enumerate() {
            *o = self.log_norm[j] - 0.5 * self.mahal(j, z);
            mx = mx.max(*o);
        }
        let mut s = 0.0;
        for o in out.iter_mut() {
            *o = (*o - mx).exp();
            s += *o;
        }
        for o in out.iter_mut() {
            *o /= s;
        }
        Ok(())
    }

    /// p_k(z) for a batch of latents (B x D) -> B x K.
    pub fn responsibilities(&self, z: ArrayView2<f64>) -> Result<Array2<f64>> {
        self.check_batch(z)?;
        let mut out = Array2::zeros((z.nrows(), self.k));
        let mut row = vec![0.0; self.d];
        let mut p = vec![0.0; self.k];
        for (i, zr) in z.outer_iter().enumerate() {
            row.iter_mut().zip(zr.iter()).for_each(|(a, b)| *a = *b);
            self.responsibilities_into(&row, &mut p)?;
            out.row_mut(i).iter_mut().zip(&p).for_each(|(a, b)| *a = *b);
        }
        Ok(out)
    }

    fn check_batch(&self, z: ArrayView2<f64>) -> Result<()> {
        if z.nrows() == 0 {
            return Err(Error::input("empty batch of latents"));
        }
        if z.ncols() != self.d {
            return Err(Error::input(format!(
                "latents have {} columns but D = {}",
                z.ncols(),
                self.d
            )));
        }
        if z.iter().any(|v| !v.is_finite()) {
            return Err(Error::input("latents contain a non-finite value"));
        }
        Ok(())
    }

    /// `KL(N(mu, diag(var)) || N(mu_k, Sigma_k))` for every k into `out`.
    pub fn kl_into(&self, mu: &[f64], var: &[f64], out: &mut [f64]) -> Result<()> {
        self.check(mu, "q mean")?;
        self.check(var, "q variance")?;
        if var.iter().any(|&v| v <= 0.0) {
            return Err(Error::input("q variance must be > 0"));
        }
        if out.len() != self.k {
            return Err(Error::input(format!(
                "output has length {} but K = {}",
                out.len(),
                self.k
            )));
        }
        let d = self.d;
        let logdet_q: f64 = var.iter().map(|v| v.ln()).sum();
        for (j, o) in out.iter_mut().enumerate() {
            let trace = match self.obs {
                ObsKind::Diag => {
                    let p = &self.factor[j * d..(j + 1) * d];
                    p.iter().zip(var).map(|(a, b)| a * b).sum::<f64>()
                }
                ObsKind::Full => {
                    // tr(Sigma^-1 S) = sum_a var_a ||L^-1 e_a||^2 with S diagonal.
                    let l = &self.factor[j * d * d..(j + 1) * d * d];
                    let mut tr = 0.0;
                    let mut y = vec![0.0; d];
                    for (a, &va) in var.iter().enumerate() {
                        for r in 0..d {
                            let mut s = if r == a { 1.0 } else { 0.0 };
                            for t in 0..r {
                                s -= l[r * d + t] * y[t];
                            }
                            y[r] = s / l[r * d + r];
                        }
                        tr += va * y.iter().map(|v| v * v).sum::<f64>();
                    }
                    tr
                }
            };
            *o = 0.5 * (trace + self.mahal(j, mu) - d as f64 + self.logdet[j] - logdet_q);
        }
        Ok(())
    }

    /// `f_R = sum_k p_k |z - mu_k|` into `out` (length D).
    pub fn relation_into(&self, z: &[f64], p: &[f64], out: &mut [f64]) -> Result<()> {
        self.check(z, "latent")?;
        if p.len() != self.k || out.len() != self.d {
            return Err(Error::input("relation: p must have K entries and out D"));
        }
        let d = self.d;
        out.fill(0.0);
        for (j, &pj) in p.iter().enumerate() {
            let m = &self.means[j * d..(j + 1) * d];
            for a in 0..d {
                out[a] += pj * (z[a] - m[a]).abs();
            }
        }
        Ok(())
    }

    /// Indices of the `top` largest entries of `p`, largest first (ties by index).
    pub fn top_k(p: &[f64], top: usize) -> Vec<usize> {
        let mut idx: Vec<usize> = (0..p.len()).collect();
        let t = top.min(p.len());
        if t == 0 {
            return Vec::new();
        }
        idx.select_nth_unstable_by(t - 1, |&a, &b| p[b].total_cmp(&p[a]).then(a.cmp(&b)));
        idx.truncate(t);
        idx.sort_by(|&a, &b| p[b].total_cmp(&p[a]).then(a.cmp(&b)));
        idx
    }

    /// Every knowledge term for a batch: latents `z`, encoder means `mu` and variances `var`
    /// (all B x D), and `top` indices per latent.
    pub fn terms(
        &self,
        z: ArrayView2<f64>,
        mu: ArrayView2<f64>,
        var: ArrayView2<f64>,
        top: usize,
    ) -> Result<KnowledgeTerms> {
        self.check_batch(z)?;
        if mu.dim() != z.dim() || var.dim() != z.dim() {
            return Err(Error::input("z, mu and var must all be B x D"));
        }
        let (b, k, d) = (z.nrows(), self.k, self.d);
        let mut out = KnowledgeTerms {
            p: Array2::zeros((b, k)),
            kl: Array2::zeros((b, k)),
            l_kl: vec![0.0; b],
            relation: Array2::zeros((b, d)),
            top: Vec::with_capacity(b),
        };
        let (mut zr, mut mr, mut vr) = (vec![0.0; d], vec![0.0; d], vec![0.0; d]);
        let (mut p, mut kl, mut rel) = (vec![0.0; k], vec![0.0; k], vec![0.0; d]);
        for i in 0..b {
            for a in 0..d {
                zr[a] = z[[i, a]];
                mr[a] = mu[[i, a]];
                vr[a] = var[[i, a]];
            }
            self.responsibilities_into(&zr, &mut p)?;
            self.kl_into(&mr, &vr, &mut kl)?;
            self.relation_into(&zr, &p, &mut rel)?;
            out.l_kl[i] = p.iter().zip(&kl).map(|(a, b)| a * b).sum();
            out.p
                .row_mut(i)
                .iter_mut()
                .zip(&p)
                .for_each(|(a, b)| *a = *b);
            out.kl
                .row_mut(i)
                .iter_mut()
                .zip(&kl)
                .for_each(|(a, b)| *a = *b);
            out.relation
                .row_mut(i)
                .iter_mut()
                .zip(&rel)
                .for_each(|(a, b)| *a = *b);
            out.top.push(Self::top_k(&p, top));
        }
        Ok(out)
    }

    /// Diagonal variances (diagonal model), for callers that need them.
    pub fn variances(&self) -> &[f64] {
        &self.var
    }
}
