//! The knowledge stage's published snapshot is the differential collection's: it equals the
//! exact (fixed-point) snapshot of the sequential knowledge space bit for bit, on 1 and 2
//! workers, round after round; and perturbing the collection's input changes it.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use ndarray::Array2;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use stellar_knowledge::{KnowledgeConfig, KnowledgeSnapshot, KnowledgeSpace, SpaceKind, Summary};
use stellar_memovb::{
    FitKnowledge, RoundLatents, Update, decode, exact_snapshot, exact_total, run_rounds_fixed,
    snapshot_from_total,
};
use timely::dataflow::operators::{Input, Inspect, Probe};
use timely::dataflow::{InputHandle, ProbeHandle};

/// Two clusters per task, tasks far apart: a space that grows a component or two per task.
fn latents(task: usize, round: usize, n: usize) -> Array2<f64> {
    let mut rng = StdRng::seed_from_u64((task * 100 + round) as u64);
    Array2::from_shape_fn((n, 3), |(i, j)| {
        let centre = task as f64 * 6.0 + if i % 2 == 0 { 0.0 } else { 2.0 };
        centre + 0.3 * (rng.random::<f64>() - 0.5) + 0.1 * j as f64
    })
}

fn config() -> KnowledgeConfig {
    KnowledgeConfig {
        batches: 3,
        laps: 4,
        birth_threshold: Some(5),
        ..KnowledgeConfig::default()
    }
}

/// (task, round) of every update in the scenario: two tasks, three rounds each.
const ROUNDS: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)];

fn sequential(n: usize) -> Vec<KnowledgeSnapshot> {
    let mut space = KnowledgeSpace::new(config(), 3, SpaceKind::Tasks).unwrap();
    ROUNDS
        .iter()
        .map(|&(task, round)| {
            space
                .update(task, 17 + task as u64, latents(task, round, n).view(), None)
                .unwrap();
            exact_snapshot(space.memo()).unwrap().unwrap()
        })
        .collect()
}

/// The published snapshots, and the slices every worker summarised (gathered on worker 0).
fn through_the_graph(workers: usize, n: usize) -> (Vec<KnowledgeSnapshot>, BTreeMap<usize, u64>) {
    let seen = Arc::new(Mutex::new(Vec::new()));
    let sink = Arc::clone(&seen);
    let summarized = Arc::new(Mutex::new(BTreeMap::new()));
    let by_worker = Arc::clone(&summarized);
    timely::execute(timely::Config::process(workers), move |worker| {
        let mut input = InputHandle::new();
        let probe = ProbeHandle::new();
        let sink = Arc::clone(&sink);
        let by_worker = Arc::clone(&by_worker);
        worker.dataflow::<u64, _, _>(|scope| {
            let space = KnowledgeSpace::new(config(), 3, SpaceKind::Tasks).unwrap();
            let knowledge = scope
                .input_from(&mut input)
                .container::<Vec<RoundLatents>>()
                .fit_knowledge(space);
            knowledge
                .failures
                .inspect(|f| panic!("knowledge update failed: {:?}", f.error));
            knowledge.summarized.inspect(move |s| {
                *by_worker.lock().unwrap().entry(s.worker).or_insert(0) += s.slices;
            });
            knowledge
                .updates
                .inspect(move |u| {
                    sink.lock()
                        .unwrap()
                        .push((u.task, u.round, u.snapshot.clone()))
                })
                .probe_with(&probe);
        });
        for (i, &(task, round)) in ROUNDS.iter().enumerate() {
            // The latents reach the knowledge stage on worker 0, as they do in the pipeline.
            if worker.index() == 0 {
                input.send(RoundLatents {
                    task,
                    round,
                    step: round * 5,
                    moves_seed: 17 + task as u64,
                    z_task: Arc::new(latents(task, round, n)),
                    z_skill: None,
                    encode_time: Default::default(),
                });
            }
            input.advance_to(i as u64 + 1);
            worker.step_while(|| probe.less_than(input.time()));
        }
    })
    .unwrap();
    let mut got = seen.lock().unwrap().clone();
    got.sort_by_key(|(t, r, _)| (*t, *r));
    assert_eq!(
        got.iter().map(|(t, r, _)| (*t, *r)).collect::<Vec<_>>(),
        ROUNDS.to_vec(),
        "one snapshot per round"
    );
    let summarized = summarized.lock().unwrap().clone();
    (got.into_iter().map(|(_, _, s)| s).collect(), summarized)
}

#[test]
fn the_published_snapshots_are_the_exact_sequential_ones_on_one_worker() {
    let expected = sequential(60);
    assert!(
        expected.last().unwrap().k > expected[0].k,
        "the space grows"
    );
    assert_eq!(through_the_graph(1, 60).0, expected);
}

#[test]
fn the_published_snapshots_are_the_exact_sequential_ones_on_two_workers() {
    assert_eq!(through_the_graph(2, 60).0, sequential(60));
}

#[test]
fn every_worker_summarises_slices_and_the_snapshots_stay_the_same_bits() {
    // 900 points in 3 batches: 300 per batch, 3 slices each (SLICE_ROWS = 128), 9 slices a
    // round over 3 workers.
    assert_eq!(stellar_memovb::SLICE_ROWS, 128);
    let expected = sequential(900);
    let (one, alone) = through_the_graph(1, 900);
    assert_eq!(one, expected);
    assert_eq!(alone.keys().copied().collect::<Vec<_>>(), vec![0]);
    let (three, shared) = through_the_graph(3, 900);
    assert_eq!(three, expected);
    assert_eq!(shared.keys().copied().collect::<Vec<_>>(), vec![0, 1, 2]);
    assert!(shared.values().all(|&s| s > 0), "{shared:?}");
    assert_eq!(
        shared.values().sum::<u64>(),
        alone[&0],
        "the same slices, spread over the workers"
    );
}

#[test]
fn the_exact_snapshot_agrees_with_memovb_to_float_precision() {
    // Fixed point differs from memoVB's own f64 sums only in the last bits.
    let mut space = KnowledgeSpace::new(config(), 3, SpaceKind::Tasks).unwrap();
    space.update(0, 1, latents(0, 0, 90).view(), None).unwrap();
    let exact = exact_snapshot(space.memo()).unwrap().unwrap();
    let float = space.memo().snapshot().unwrap();
    assert_eq!(exact.k, float.k);
    for (a, b) in exact
        .means
        .iter()
        .flatten()
        .zip(float.means.iter().flatten())
    {
        assert!((a - b).abs() <= 1e-12 * a.abs().max(1.0), "{a} vs {b}");
    }
    for (a, b) in exact.counts.iter().zip(&float.counts) {
        assert!((a - b).abs() <= 1e-12 * a.abs().max(1.0), "{a} vs {b}");
    }
}

#[test]
fn perturbing_the_collections_input_changes_the_snapshot() {
    let mut space = KnowledgeSpace::new(config(), 3, SpaceKind::Tasks).unwrap();
    space.update(0, 1, latents(0, 0, 90).view(), None).unwrap();
    let memo = space.memo();
    let cfg = memo.config().clone();
    let batches: Vec<Summary> = memo.batches().iter().map(|b| b.ss.clone()).collect();
    // Batch 0's summary with its points moved by +1 in the first dimension.
    let b0 = &memo.batches()[0];
    let mut moved = b0.x.clone();
    moved.column_mut(0).mapv_inplace(|v| v + 1.0);
    let perturbed = Summary::from_resp(cfg.obs, moved.view(), b0.resp.view()).unwrap();
    let rounds = vec![
        batches
            .iter()
            .enumerate()
            .map(|(b, ss)| Update::Insert(b as u64, ss.clone()))
            .collect(),
        vec![
            Update::Retract(0, batches[0].clone()),
            Update::Insert(0, perturbed.clone()),
        ],
    ];
    for workers in [1, 2] {
        let totals = run_rounds_fixed(workers, &rounds).unwrap();
        let before =
            snapshot_from_total(&cfg, memo.d(), memo.k(), memo.version(), &totals[0]).unwrap();
        let after =
            snapshot_from_total(&cfg, memo.d(), memo.k(), memo.version(), &totals[1]).unwrap();
        assert_eq!(totals[0], exact_total(memo).unwrap(), "{workers} worker(s)");
        // exact_snapshot adds memoVB's component ids and slots to the collection's snapshot.
        let ids = (
            memo.component_ids().to_vec(),
            memo.component_slots().to_vec(),
        );
        assert_eq!(
            before.clone().with_identity(ids.0, ids.1),
            exact_snapshot(memo).unwrap().unwrap()
        );
        assert_ne!(
            before.means, after.means,
            "the perturbation reaches the snapshot"
        );
        // Only the components batch 0 holds mass in move, by the shift of that mass.
        let shift: Vec<f64> = (0..memo.k())
            .map(|k| after.means[k][0] - before.means[k][0])
            .collect();
        let ss_after = decode(cfg.obs, memo.d(), memo.k(), totals[1].iter());
        for (k, moved) in shift.iter().enumerate() {
            let share = b0.resp.column(k).sum() / ss_after.n[k];
            // The posterior mean moves by kappa-weighted share of the shift (kappa0 tiny).
            assert!(
                (moved - share).abs() < 1e-3,
                "component {k}: mean moved {moved} for a {share} share"
            );
        }
    }
}
