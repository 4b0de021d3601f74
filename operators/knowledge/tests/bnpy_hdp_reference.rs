//! The HDP's memoVB laps and a merge round reproduce `tests/bnpy_hdp_reference.json`, values
//! computed by bnpy itself (commit ffc2242, HDPTopicModel + DiagGauss) with
//! `scripts/python/bnpy_hdp_reference.py`, to 1e-8 relative: the initial global step, every
//! batch's local step (doc-topic counts, iteration count) and global step (rho, omega, ELBO),
//! the state after each lap (counts, E[beta], summaries, topic posteriors, ELBO terms,
//! responsibilities) and every merge trial (proposed rho and ELBO, accepted or not).

#![allow(clippy::needless_range_loop)] // index arithmetic mirrors the script

use std::path::PathBuf;

use ndarray::{Array2, Axis};
use serde_json::Value;
use stellar_knowledge::hdp::HdpMemo;
use stellar_knowledge::{KnowledgeConfig, ModelKind};

const TOL: f64 = 1e-8;

fn reference() -> Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/bnpy_hdp_reference.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("reference field `{key}` is not a number"))
}

fn vec_of(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap_or_else(|| panic!("not a number: {x}")))
        .collect()
}

/// Relative 1e-8, or absolute 1e-8 of `scale` for entries near zero.
fn close(what: &str, got: f64, want: f64, scale: f64) {
    let err = (got - want).abs();
    assert!(
        err <= TOL * want.abs().max(got.abs()) || err <= TOL * scale * 1e-3,
        "{what}: got {got:e}, bnpy {want:e} (rel err {:e})",
        err / want.abs().max(1e-300)
    );
}

fn close_vec(what: &str, got: &[f64], want: &Value, scale: f64) {
    let want = vec_of(want);
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        close(&format!("{what}[{i}]"), *g, *w, scale);
    }
}

/// The script's `make_data` and `init_resp`, operation for operation.
fn data(r: &Value) -> Vec<(Array2<f64>, Array2<f64>)> {
    let d = &r["data"];
    let (dim, t_n, g_n, n_per) = (
        f(d, "D") as usize,
        f(d, "T") as usize,
        f(d, "G") as usize,
        f(d, "N_PER") as usize,
    );
    let (spread, amp) = (f(d, "SPREAD"), f(d, "AMP"));
    let kinit = f(&r["settings"], "KINIT") as usize;
    let mut n = 0usize;
    let mut out = Vec::new();
    for j in 0..g_n {
        let mut x = Array2::zeros((2 * n_per, dim));
        let mut resp = Array2::from_elem((2 * n_per, kinit), 0.3 / (kinit - 1) as f64);
        let mut row = 0;
        for t in [j % t_n, (j + 1) % t_n] {
            let mut centre = vec![0.0; dim];
            centre[t % dim] = spread * (1 + t / dim) as f64;
            for _ in 0..n_per {
                for a in 0..dim {
                    x[[row, a]] = centre[a] + amp * (0.7 * (n + 1) as f64 * (a + 1) as f64).sin();
                }
                let col = if t == 0 && n % 2 == 1 { 4 } else { t };
                resp[[row, col]] = 0.7;
                row += 1;
                n += 1;
            }
        }
        out.push((x, resp));
    }
    out
}

fn check_state(what: &str, memo: &HdpMemo, want: &Value) {
    let t = memo.total().unwrap_or_else(|| panic!("{what}: no summary"));
    let g = memo.global().unwrap_or_else(|| panic!("{what}: no model"));
    let scale = t.obs.total();
    assert_eq!(t.k(), f(want, "K") as usize, "{what}: K");
    close_vec(
        &format!("{what} N_k"),
        t.obs.n.as_slice().unwrap_or(&[]),
        &want["N_k"],
        scale,
    );
    close_vec(&format!("{what} rho"), &g.rho, &want["rho"], 1.0);
    close_vec(&format!("{what} omega"), &g.omega, &want["omega"], 1.0);
    let (mut beta, rem) = g.beta();
    beta.push(rem);
    close_vec(&format!("{what} Ebeta"), &beta, &want["Ebeta"], 1.0);
    close_vec(
        &format!("{what} sumLogPi"),
        &t.sum_log_pi.to_vec(),
        &want["sumLogPi"],
        scale,
    );
    let rem_vec = vec_of(&want["sumLogPiRemVec"]);
    close(
        &format!("{what} sumLogPiRem"),
        t.sum_log_pi_rem,
        rem_vec[rem_vec.len() - 1],
        scale,
    );
    assert!(rem_vec[..rem_vec.len() - 1].iter().all(|&v| v == 0.0));
    close_vec(
        &format!("{what} gammalnTheta"),
        &t.gammaln_theta.to_vec(),
        &want["gammalnTheta"],
        scale,
    );
    close_vec(
        &format!("{what} slackTheta"),
        &t.slack_theta.to_vec(),
        &want["slackTheta"],
        scale,
    );
    close_vec(
        &format!("{what} Hresp"),
        &t.obs.entropy.to_vec(),
        &want["Hresp"],
        scale,
    );
    for k in 0..t.k() {
        // A nearly empty topic's mean is a ratio of masses ~1e-6 built from responsibilities
        // ~1e-8, whose last digits psi near 0 amplifies: compared at 1e-5 there.
        if t.obs.n[k] < 1e-3 {
            for (field, got) in [
                ("post_m", g.obs.m.row(k)),
                ("post_beta", g.obs.scale.row(k)),
            ] {
                for (a, (x, y)) in got.iter().zip(vec_of(&want[field][k])).enumerate() {
                    let err = (x - y).abs();
                    assert!(
                        err <= 1e-5 * y.abs().max(1e-12),
                        "{what} {field}[{k}][{a}]: {x:e} vs {y:e}"
                    );
                }
            }
            continue;
        }
        close_vec(
            &format!("{what} post_m[{k}]"),
            &g.obs.m.row(k).to_vec(),
            &want["post_m"][k],
            1.0,
        );
        close_vec(
            &format!("{what} post_beta[{k}]"),
            &g.obs.scale.row(k).to_vec(),
            &want["post_beta"][k],
            1.0,
        );
    }
    close_vec(
        &format!("{what} post_nu"),
        &g.obs.nu.to_vec(),
        &want["post_nu"],
        1.0,
    );
    close_vec(
        &format!("{what} post_kappa"),
        &g.obs.kappa.to_vec(),
        &want["post_kappa"],
        1.0,
    );
    let e = memo.elbo().unwrap_or_else(|e| panic!("{what}: {e}"));
    let w = &want["elbo"];
    for (name, got, key) in [
        ("Lalloc", e.alloc, "Lalloc"),
        ("Lslack", e.slack, "Lslack"),
        ("LcDtheta", e.c_d_theta, "LcDtheta"),
        ("Lentropy", e.entropy, "Lentropy"),
        ("Ldata", e.data, "Ldata"),
        ("total", e.total, "total"),
    ] {
        close(
            &format!("{what} {name}"),
            got,
            f(w, key),
            f(w, "total").abs(),
        );
    }
    // The optimiser reached the optimum, as the reference's polished rho did.
    assert!(g.grad_inf < 1e-9, "{what}: sticks gradient {}", g.grad_inf);
}

#[test]
fn memovb_laps_and_merges_match_bnpy() {
    let r = reference();
    let s = &r["settings"];
    let cfg = KnowledgeConfig {
        model: ModelKind::Hdp,
        gamma0: f(s, "gamma"),
        alpha: f(s, "alpha"),
        sf: f(s, "sF"),
        kappa0: f(s, "kappa"),
        ..KnowledgeConfig::default()
    };
    assert_eq!(
        f(s, "nCoordAscentItersLP") as usize,
        stellar_knowledge::hdp::memo::LOCAL_ITERS
    );
    assert_eq!(f(s, "convThrLP"), stellar_knowledge::hdp::memo::LOCAL_THR);
    let groups = data(&r);
    let d = groups[0].0.ncols();
    let mut memo = HdpMemo::new(cfg, d).unwrap_or_else(|e| panic!("{e}"));
    memo.init_from_resp(groups)
        .unwrap_or_else(|e| panic!("{e}"));
    check_state("init", &memo, &r["init"]);

    let merge_lap = f(s, "merge_lap") as usize;
    let laps = r["laps"].as_array().unwrap_or_else(|| panic!("no laps"));
    let mut merges_checked = 0;
    for rec in laps {
        let lap = f(rec, "lap") as usize;
        let plan = (lap == merge_lap).then(|| memo.plan_merges());
        if let Some(p) = &plan {
            let want: Vec<Vec<f64>> = rec["merge"]["pairs"]
                .as_array()
                .unwrap_or_else(|| panic!("no pairs"))
                .iter()
                .map(vec_of)
                .collect();
            let got: Vec<Vec<f64>> = p
                .iter()
                .map(|&(a, b)| vec![memo.uids()[a] as f64, memo.uids()[b] as f64])
                .collect();
            assert_eq!(got, want, "lap {lap}: planned merge pairs");
        }
        if lap == 1 {
            memo.full_pass().unwrap_or_else(|e| panic!("{e}"));
        }
        for (b, want) in rec["batches"]
            .as_array()
            .unwrap_or_else(|| panic!("no batches"))
            .iter()
            .enumerate()
        {
            if lap > 1 {
                memo.visit(b).unwrap_or_else(|e| panic!("{e}"));
            }
            let what = format!("lap {lap} batch {b}");
            let bt = &memo.batches()[b];
            let n_b = bt.x.nrows() as f64;
            close_vec(
                &format!("{what} DocTopicCount"),
                &bt.local.doc_topic_count.to_vec(),
                &want["DocTopicCount"][0],
                n_b,
            );
            assert_eq!(
                bt.local.iters,
                f(want, "lp_iters") as usize,
                "{what}: local-step iterations"
            );
            if lap > 1 || b + 1 == memo.batches().len() {
                let g = memo.global().unwrap_or_else(|| panic!("{what}: no model"));
                close_vec(&format!("{what} rho"), &g.rho, &want["rho"], 1.0);
                close_vec(&format!("{what} omega"), &g.omega, &want["omega"], 1.0);
                let e = memo.elbo().unwrap_or_else(|e| panic!("{e}")).total;
                close(&format!("{what} ELBO"), e, f(want, "elbo_total"), e.abs());
            }
        }
        check_state(&format!("lap {lap}"), &memo, &rec["after_lap"]);
        let resp: Vec<Array2<f64>> = memo
            .batches()
            .iter()
            .map(|b| b.local.resp.clone())
            .collect();
        let views: Vec<_> = resp.iter().map(|a| a.view()).collect();
        let all = ndarray::concatenate(Axis(0), &views).unwrap_or_else(|e| panic!("{e}"));
        let rows = [0, 1, all.nrows() - 1];
        for (i, &row) in rows.iter().enumerate() {
            close_vec(
                &format!("lap {lap} resp row {row}"),
                &all.row(row).to_vec(),
                &rec["resp_rows_0_1_last"][i],
                1.0,
            );
        }
        if let Some(p) = plan {
            let got = memo.run_merges(&p).unwrap_or_else(|e| panic!("{e}"));
            let trials: Vec<&Value> = rec["merge"]["trials"]
                .as_array()
                .unwrap_or_else(|| panic!("no trials"))
                .iter()
                .filter(|t| t["skipped"] == Value::Bool(false))
                .collect();
            assert_eq!(got.trials.len(), trials.len(), "lap {lap}: merges tried");
            for (g, w) in got.trials.iter().zip(trials) {
                let pair = vec_of(&w["pair"]);
                assert_eq!(
                    vec![g.0.0 as f64, g.0.1 as f64],
                    pair,
                    "lap {lap}: merge pair"
                );
                close(
                    &format!("merge {pair:?} ELBO"),
                    g.1,
                    f(w, "prop_elbo_total"),
                    g.1.abs(),
                );
                assert_eq!(Value::Bool(g.2), w["accepted"], "merge {pair:?}: accepted");
                merges_checked += usize::from(g.2);
            }
            check_state(
                &format!("lap {lap} after merges"),
                &memo,
                &rec["after_merge"],
            );
        }
    }
    assert!(
        merges_checked >= 1,
        "the reference run accepts at least one merge"
    );
}
