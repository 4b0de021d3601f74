//! Speed of the knowledge space against bnpy's figures on the same data.
//!
//! Data (no files needed): N = 3000 latents, D = 10, eight well-separated clusters (centres
//! N(0, 3^2), noise 0.3), DiagGauss, gamma0 = 5, sF = 1e-5: what operators/knowledge/tests/reference/README.md
//! timed bnpy on. Run: `cargo run --release -p stellar-knowledge --example bench_knowledge`.

#![allow(clippy::needless_range_loop)] // index arithmetic mirrors the formulas

use std::time::Instant;

use ndarray::Array2;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use stellar_knowledge::summary::Summary;
use stellar_knowledge::{
    DpmmModel, KnowledgeConfig, KnowledgeIndex, KnowledgeSnapshot, MemoVb, ObsKind, Prior,
};

const N: usize = 3000;
const D: usize = 10;
/// bnpy, one full-batch lap (local + global), K = 5 / 20 / 50, in ms.
const BNPY_LAP_MS: [(usize, f64); 3] = [(5, 9.5), (20, 13.3), (50, 21.8)];
/// bnpy memoVB, 5 batches, birth + merge, 10 laps from K = 1, in s (finds K = 8).
const BNPY_MEMO_S: f64 = 2.16;

fn data(rng: &mut StdRng) -> Array2<f64> {
    let c = Normal::new(0.0, 3.0).expect("normal");
    let e = Normal::new(0.0, 0.3).expect("normal");
    let centres: Vec<Vec<f64>> = (0..8)
        .map(|_| (0..D).map(|_| c.sample(rng)).collect())
        .collect();
    Array2::from_shape_fn((N, D), |(i, a)| centres[i % 8][a] + e.sample(rng))
}

fn time<F: FnMut()>(reps: usize, mut f: F) -> f64 {
    f();
    let t = Instant::now();
    for _ in 0..reps {
        f();
    }
    t.elapsed().as_secs_f64() / reps as f64
}

fn main() -> anyhow::Result<()> {
    let mut rng = StdRng::seed_from_u64(0);
    let x = data(&mut rng);
    let cfg = KnowledgeConfig::default();
    let prior = Prior::new(ObsKind::Diag, D, cfg.sf, cfg.kappa0);
    println!(
        "N = {N}, D = {D}, DiagGauss, gamma0 = {}, sF = {} (one core)",
        cfg.gamma0, cfg.sf
    );
    println!(
        "{:>4} {:>11} {:>11} {:>11} {:>11} {:>9} {:>13}",
        "K", "local ms", "summary ms", "global ms", "lap ms", "bnpy ms", "speed-up"
    );
    for (k, bnpy) in BNPY_LAP_MS {
        let mut resp = Array2::from_shape_fn((N, k), |_| rng.random::<f64>() + 0.01);
        for mut row in resp.outer_iter_mut() {
            let s: f64 = row.sum();
            row.mapv_inplace(|v| v / s);
        }
        let ss = Summary::from_resp(ObsKind::Diag, x.view(), resp.view())?;
        let model = DpmmModel::global_step(&prior, cfg.gamma1, cfg.gamma0, &ss)?;
        let reps = 40;
        let t_local = time(reps, || {
            let _ = model.local_step(x.view());
        });
        let t_summary = time(reps, || {
            let _ = Summary::from_resp(ObsKind::Diag, x.view(), resp.view());
        });
        let t_global = time(reps, || {
            let _ = DpmmModel::global_step(&prior, cfg.gamma1, cfg.gamma0, &ss)
                .and_then(|m| m.elbo(&ss));
        });
        let mut m = model.clone();
        let t_lap = time(reps, || {
            if let Ok((_, s)) = m.summarize(x.view())
                && let Ok(next) = DpmmModel::global_step(&prior, cfg.gamma1, cfg.gamma0, &s)
            {
                m = next;
            }
        });
        println!(
            "{k:>4} {:>11.3} {:>11.3} {:>11.3} {:>11.3} {:>9.1} {:>12.1}x",
            t_local * 1e3,
            t_summary * 1e3,
            t_global * 1e3,
            t_lap * 1e3,
            bnpy,
            bnpy / (t_lap * 1e3)
        );
    }

    let memo_cfg = KnowledgeConfig {
        batches: 5,
        laps: 10,
        ..KnowledgeConfig::default()
    };
    let t = Instant::now();
    let m = MemoVb::fit(memo_cfg.clone(), x.view())?;
    let secs = t.elapsed().as_secs_f64();
    let laps = m.history().len();
    println!(
        "memoVB 5 batches, moves, from K = 1: {secs:.3} s for {laps} laps (stopped when converged), K = {} \
         (bnpy: {BNPY_MEMO_S} s for 10 laps, K = 8; speed-up {:.1}x, per lap {:.1}x)",
        m.k(),
        BNPY_MEMO_S / secs,
        (BNPY_MEMO_S / 10.0) / (secs / laps as f64)
    );
    let mut full = MemoVb::new(memo_cfg, D)?;
    full.add_data(x.view())?;
    let t = Instant::now();
    let mut done = 0;
    for _ in 0..10 {
        full.lap()?;
        done += 1;
    }
    let secs = t.elapsed().as_secs_f64();
    println!(
        "memoVB 5 batches, moves, 10 laps forced: {secs:.3} s, K = {} (bnpy {BNPY_MEMO_S} s: {:.1}x)",
        full.k(),
        BNPY_MEMO_S / secs
    );
    let _ = done;

    println!(
        "{:>4} {:>22} {:>26}",
        "K", "p_k per latent (us)", "p_k + KL + f_R + top-3 (us)"
    );
    for k in [5usize, 20, 50] {
        let means: Vec<Vec<f64>> = (0..k).map(|j| x.row(j * 7).to_vec()).collect();
        let snap = KnowledgeSnapshot {
            format: stellar_knowledge::snapshot::SNAPSHOT_FORMAT,
            version: 1,
            model: stellar_knowledge::ModelKind::Dpmm,
            obs: ObsKind::Diag,
            k,
            d: D,
            counts: vec![N as f64 / k as f64; k],
            means,
            variances: vec![vec![0.09; D]; k],
            covariances: None,
            weights: vec![0.9 / k as f64; k],
            elbo: None,
            ids: Vec::new(),
            slots: Vec::new(),
        };
        let idx = KnowledgeIndex::new(&snap)?;
        let var = Array2::from_elem((N, D), 0.05);
        let t_p = time(5, || {
            let _ = idx.responsibilities(x.view());
        });
        let t_all = time(5, || {
            let _ = idx.terms(x.view(), x.view(), var.view(), 3);
        });
        println!(
            "{k:>4} {:>22.3} {:>26.3}",
            t_p / N as f64 * 1e6,
            t_all / N as f64 * 1e6
        );
    }
    Ok(())
}
