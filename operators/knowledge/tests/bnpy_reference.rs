//! Full-batch VB from the fixed initialisation reproduces every field of
//! `tests/bnpy_dpmm_reference.json` (bnpy commit ffc2242; `tests/reference/README.md` says how it
//! was made) to 1e-9 relative.

#![allow(clippy::needless_range_loop)] // index arithmetic mirrors the formulas

use std::path::PathBuf;

use ndarray::Array2;
use serde_json::Value;
use stellar_knowledge::obs::Prior;
use stellar_knowledge::summary::Summary;
use stellar_knowledge::{DpmmModel, ObsKind};

const TOL: f64 = 1e-9;

fn reference_path() -> PathBuf {
    // Read at run time: a shared target directory may run a binary built in another checkout.
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .join("tests/bnpy_dpmm_reference.json")
}

/// The README's `make_data(D, K, N_per, spread = 1, amp = 0.8)`, operation for operation.
fn make_data(d: usize, k: usize, n_per: usize) -> (Array2<f64>, Vec<usize>) {
    let (spread, amp) = (1.0_f64, 0.8_f64);
    let mut x = Array2::zeros((k * n_per, d));
    let mut labels = Vec::new();
    let mut n = 0usize;
    for c in 0..k {
        let mut centre = vec![0.0; d];
        centre[c % d] = spread * (1 + c / d) as f64;
        for _ in 0..n_per {
            for j in 0..d {
                x[[n, j]] = centre[j] + amp * (0.7 * (n + 1) as f64 * (j + 1) as f64).sin();
            }
            labels.push(c);
            n += 1;
        }
    }
    (x, labels)
}

fn init_resp(labels: &[usize], kinit: usize) -> Array2<f64> {
    let mut r = Array2::zeros((labels.len(), kinit));
    for (i, &l) in labels.iter().enumerate() {
        if kinit == 1 {
            r[[i, 0]] = 1.0;
            continue;
        }
        for j in 0..kinit {
            r[[i, j]] = 0.3 / (kinit - 1) as f64;
        }
        r[[i, l % kinit]] = 0.7;
    }
    r
}

fn close(case: &str, it: usize, field: &str, got: f64, want: f64) {
    let err = (got - want).abs();
    assert!(
        err <= TOL * want.abs().max(got.abs()) || err <= 1e-300,
        "{case} iter {it} {field}: got {got:e}, bnpy {want:e} (rel err {:e})",
        err / want.abs()
    );
}

fn vec_of(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default()
}

fn close_vec(case: &str, it: usize, field: &str, got: &[f64], want: &Value) {
    let want = vec_of(want);
    assert_eq!(got.len(), want.len(), "{case} iter {it} {field}: length");
    for (i, (g, w)) in got.iter().zip(want.iter()).enumerate() {
        close(case, it, &format!("{field}[{i}]"), *g, *w);
    }
}

#[test]
fn every_field_of_every_case_matches_bnpy() {
    let path = reference_path();
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let cases: Value = serde_json::from_str(&text).expect("reference JSON");
    let cases = cases.as_array().expect("a list of cases");
    assert_eq!(cases.len(), 4, "expected the four reference cases");
    let mut checked = 0usize;
    for case in cases {
        let name = case["case"].as_str().expect("case name");
        let kind = match case["obs"].as_str() {
            Some("DiagGauss") => ObsKind::Diag,
            Some("Gauss") => ObsKind::Full,
            other => panic!("{name}: unknown obs {other:?}"),
        };
        let d = case["D"].as_u64().expect("D") as usize;
        let k_true = case["K_true"].as_u64().expect("K_true") as usize;
        let n = case["N"].as_u64().expect("N") as usize;
        let (g1, g0) = (
            case["gamma1"].as_f64().expect("g1"),
            case["gamma0"].as_f64().expect("g0"),
        );
        let sf = case["sF"].as_f64().expect("sF");
        let kappa = case["kappa"].as_f64().expect("kappa");
        let iters = case["iters"].as_array().expect("iters");
        let kinit = vec_of(&iters[0]["N_k"]).len();

        let (x, labels) = make_data(d, k_true, n / k_true);
        assert_eq!(x.nrows(), n);
        let prior = Prior::new(kind, d, sf, kappa);
        assert_eq!(prior.nu, case["prior"]["nu"].as_f64().expect("prior nu"));
        assert_eq!(
            prior.kappa,
            case["prior"]["kappa"].as_f64().expect("prior kappa")
        );

        let mut resp = init_resp(&labels, kinit);
        for (it, rec) in iters.iter().enumerate() {
            assert_eq!(rec["iter"].as_u64(), Some(it as u64));
            let ss = Summary::from_resp(kind, x.view(), resp.view()).expect("summary");
            let model = DpmmModel::global_step(&prior, g1, g0, &ss).expect("global step");
            let elbo = model.elbo(&ss).expect("elbo");
            let next = model.local_step(x.view()).expect("local step");
            for (key, want) in rec.as_object().expect("iteration record") {
                match key.as_str() {
                    "iter" => {}
                    "N_k" => close_vec(name, it, key, ss.n.as_slice().expect("n"), want),
                    "eta1" => close_vec(name, it, key, &model.sticks.eta1.to_vec(), want),
                    "eta0" => close_vec(name, it, key, &model.sticks.eta0.to_vec(), want),
                    "Elogbeta" => close_vec(name, it, key, &model.sticks.elogbeta.to_vec(), want),
                    "ELBO_normalized" => {
                        close(name, it, key, elbo.normalized, want.as_f64().expect("f64"))
                    }
                    "ELBO_raw" => close(name, it, key, elbo.total, want.as_f64().expect("f64")),
                    "Ldata_raw" => close(name, it, key, elbo.data, want.as_f64().expect("f64")),
                    "Lalloc_raw" => close(name, it, key, elbo.alloc, want.as_f64().expect("f64")),
                    "Lentropy_raw" => {
                        close(name, it, key, elbo.entropy, want.as_f64().expect("f64"))
                    }
                    "post_nu" => close_vec(name, it, key, &model.obs.nu.to_vec(), want),
                    "post_kappa" => close_vec(name, it, key, &model.obs.kappa.to_vec(), want),
                    "post_m0" => close_vec(name, it, key, &model.obs.m.row(0).to_vec(), want),
                    "post_beta0" => {
                        assert_eq!(kind, ObsKind::Diag, "{name}: post_beta0 only for DiagGauss");
                        close_vec(name, it, key, &model.obs.scale.row(0).to_vec(), want)
                    }
                    "resp_next_rows_0_1_last" => {
                        let rows = want.as_array().expect("rows");
                        assert_eq!(rows.len(), 3);
                        for (r, idx) in [0, 1, n - 1].into_iter().enumerate() {
                            close_vec(
                                name,
                                it,
                                &format!("resp[{idx}]"),
                                &next.row(idx).to_vec(),
                                &rows[r],
                            );
                        }
                    }
                    other => panic!("{name}: unchecked reference field `{other}`"),
                }
                checked += 1;
            }
            resp = next;
        }
    }
    // 4 cases x 11 iterations x (14 or 15 fields).
    assert!(checked >= 4 * 11 * 14, "only {checked} fields checked");
}
