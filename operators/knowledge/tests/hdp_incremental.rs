//! memoVB's incremental HDP: groups (tasks) added one at a time end where a memoVB fit that
//! sees every group at once ends, a skill space restored from its state continues exactly, and
//! a group's skill mixture is inferred from its latents without its task index.

#![allow(clippy::needless_range_loop)] // index arithmetic mirrors the formulas

mod common;

use ndarray::{Array2, Axis};
use stellar_knowledge::hdp::{HdpMemo, HdpModel};
use stellar_knowledge::{KnowledgeConfig, ModelKind, SkillKnowledge};

/// Six groups over five topics: group j draws 60 points of topic j % 5 and 60 of (j + 1) % 5.
fn groups() -> Vec<Array2<f64>> {
    let (x, labels) = common::clusters(3, 5, 360, 4.0, 4.0, 0.4, 11);
    let mut used = [0usize; 5];
    (0..6)
        .map(|j| {
            let mut rows = Vec::new();
            for t in [j % 5, (j + 1) % 5] {
                rows.extend(
                    (0..labels.len())
                        .filter(|&i| labels[i] == t)
                        .skip(used[t])
                        .take(60),
                );
                used[t] += 60;
            }
            x.select(Axis(0), &rows)
        })
        .collect()
}

fn cfg() -> KnowledgeConfig {
    KnowledgeConfig {
        model: ModelKind::Hdp,
        // Run every fit to its fixed point so the comparison measures the end, not the path.
        laps: 200,
        count_tol: 1e-9,
        ..KnowledgeConfig::default()
    }
}

fn model(m: &HdpMemo) -> HdpModel {
    HdpModel::from_memo(m)
        .unwrap_or_else(|e| panic!("{e}"))
        .unwrap_or_else(|| panic!("no model"))
}

#[test]
fn groups_added_one_at_a_time_end_at_the_all_at_once_fit() {
    let gs = groups();
    let mut full = HdpMemo::new(cfg(), 3).unwrap_or_else(|e| panic!("{e}"));
    full.set_groups(gs.iter().cloned().enumerate().collect())
        .unwrap_or_else(|e| panic!("{e}"));
    let mut inc = HdpMemo::new(cfg(), 3).unwrap_or_else(|e| panic!("{e}"));
    for (j, x) in gs.iter().enumerate() {
        inc.set_groups(vec![(j, x.clone())])
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(inc.batches().len(), j + 1);
    }
    let (a, b) = (model(&full), model(&inc));
    assert_eq!(a.k(), 5, "all at once: K = {} ({:?})", a.k(), a.counts);
    assert_eq!(b.k(), 5, "one at a time: K = {} ({:?})", b.k(), b.counts);
    // Same topics in the same stick order (the ELBO depends on the order).
    for k in 0..5 {
        let d: f64 = (0..3)
            .map(|i| (a.obs.m[[k, i]] - b.obs.m[[k, i]]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            d < 1e-6,
            "topic {k}: means {} vs {}",
            a.obs.m.row(k),
            b.obs.m.row(k)
        );
    }
    let rel = |x: f64, y: f64| (x - y).abs() / y.abs().max(1e-12);
    let ea = full.elbo().unwrap_or_else(|e| panic!("{e}")).total;
    let eb = inc.elbo().unwrap_or_else(|e| panic!("{e}")).total;
    eprintln!(
        "ELBO all at once {ea}, one at a time {eb}, rel diff {:e}",
        rel(eb, ea)
    );
    let max_diff = |x: &[f64], y: &[f64]| {
        x.iter()
            .zip(y)
            .fold(0.0_f64, |m, (p, q)| m.max((p - q).abs()))
    };
    let dn = max_diff(
        a.counts.as_slice().unwrap_or(&[]),
        b.counts.as_slice().unwrap_or(&[]),
    );
    let db = max_diff(
        a.beta.as_slice().unwrap_or(&[]),
        b.beta.as_slice().unwrap_or(&[]),
    );
    let dw = max_diff(
        a.group_weights().as_slice().unwrap_or(&[]),
        b.group_weights().as_slice().unwrap_or(&[]),
    );
    eprintln!("max |dN_k| {dn:e}, max |dE[beta]| {db:e}, max |dE[pi]| {dw:e}");
    assert!(rel(eb, ea) < 1e-9, "ELBO {eb} vs {ea}");
    assert!(dn < 1e-6, "counts {:?} vs {:?}", b.counts, a.counts);
    // Both runs stop once no rho_k moves by more than count_tol = 1e-9 in a lap; rho and the
    // groups' E[log pi] approach their joint fixed point slowly (each lap shrinks the gap by a
    // factor close to 1), so each run can still be ~1e-8 from it: E[beta] is compared at 1e-7.
    // The ELBO is stationary there, so its gap is second order (1e-9 relative is loose).
    assert!(db < 1e-7, "E[beta] {:?} vs {:?}", b.beta, a.beta);
    assert!(dw < 1e-8, "group weights differ by {dw}");
}

#[test]
fn a_restored_skill_space_continues_exactly() {
    let gs = groups();
    let mut space = SkillKnowledge::new(cfg()).unwrap_or_else(|e| panic!("{e}"));
    for (t, x) in gs.iter().take(3).enumerate() {
        space.update(t, x.clone()).unwrap_or_else(|e| panic!("{e}"));
    }
    // A replaced group: task 1 comes back with the latents of group 3.
    space
        .update(1, gs[3].clone())
        .unwrap_or_else(|e| panic!("{e}"));
    let state = space.state();
    let json = serde_json::to_string(&state).unwrap_or_else(|e| panic!("{e}"));
    let back: stellar_knowledge::SkillState =
        serde_json::from_str(&json).unwrap_or_else(|e| panic!("{e}"));
    let mut restored = SkillKnowledge::new(cfg()).unwrap_or_else(|e| panic!("{e}"));
    restored.restore(back).unwrap_or_else(|e| panic!("{e}"));
    space
        .update(4, gs[4].clone())
        .unwrap_or_else(|e| panic!("{e}"));
    restored
        .update(4, gs[4].clone())
        .unwrap_or_else(|e| panic!("{e}"));
    for task in [0, 1, 2, 4, 9] {
        assert_eq!(
            restored
                .snapshot_for(task)
                .unwrap_or_else(|e| panic!("{e}")),
            space.snapshot_for(task).unwrap_or_else(|e| panic!("{e}")),
            "task {task}"
        );
    }
    assert_eq!(space.tasks(), vec![0, 1, 2, 4]);
}

#[test]
fn a_groups_mixture_is_inferred_from_its_latents() {
    let gs = groups();
    let mut space = SkillKnowledge::new(cfg()).unwrap_or_else(|e| panic!("{e}"));
    for (t, x) in gs.iter().enumerate() {
        space.update(t, x.clone()).unwrap_or_else(|e| panic!("{e}"));
    }
    let m = space.model().unwrap_or_else(|| panic!("no model")).clone();
    let w = m.group_weights();
    for (j, x) in gs.iter().enumerate() {
        // All of the group's latents: the local step under the final global parameters, which
        // is (up to the last global step) the group's own.
        let all = space
            .inferred_snapshot(x.view())
            .unwrap_or_else(|e| panic!("{e}"))
            .unwrap_or_else(|| panic!("no model"));
        for k in 0..m.k() {
            assert!(
                (all.weights[k] - w[[j, k]]).abs() < 1e-3,
                "group {j} topic {k}: inferred {} vs fitted {}",
                all.weights[k],
                w[[j, k]]
            );
        }
        // A short window (5 latents of each of its skills): the mass is on its two topics.
        let rows: Vec<usize> = (0..5).chain(60..65).collect();
        let window = x.select(Axis(0), &rows);
        let s = space
            .inferred_snapshot(window.view())
            .unwrap_or_else(|e| panic!("{e}"))
            .unwrap_or_else(|| panic!("no model"));
        let mut own: Vec<usize> = (0..m.k()).filter(|&k| w[[j, k]] > 0.3).collect();
        own.sort_unstable();
        assert_eq!(own.len(), 2, "group {j}: weights {:?}", w.row(j));
        let mass: f64 = own.iter().map(|&k| s.weights[k]).sum();
        assert!(
            mass > 0.9,
            "group {j}: window puts {mass} on its topics ({:?})",
            s.weights
        );
    }
    // Nothing seen yet: the top-level mixture E[beta].
    let none = Array2::<f64>::zeros((0, 3));
    let top = space
        .inferred_snapshot(none.view())
        .unwrap_or_else(|e| panic!("{e}"))
        .unwrap_or_else(|| panic!("no model"));
    assert_eq!(top.weights, m.beta.to_vec());
    // Latents of the wrong width are an error naming them.
    let bad = Array2::<f64>::zeros((2, 4));
    let err = space
        .inferred_snapshot(bad.view())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("skill latents"), "{err}");
}
