//! The knowledge update's cost on a continual run's schedule, replayed from a saved memoVB
//! state (a run's `knowledge.json`, e.g. `tests/golden/demo/t_stellar_seed0/knowledge.final.json.gz`
//! gunzipped): the state's batches, `config.batches` per task, are each task's latents; every
//! task gets `rounds` knowledge rounds, the first adding its latents, the others replacing them
//! with the same latents moved by a small seeded drift (the VAE moving on), as `cw10-cpu`'s
//! N_dp = 100, N_max = 1000 gives 10 rounds per task.
//!
//! Run: `cargo run --release -p stellar-knowledge --example bench_rounds -- STATE.json [rounds=10] [mode=fast] [tasks]`
//! (mode `fast`: the default configuration; `exact`: [`KnowledgeConfig::exact`]; `elbo_only`,
//! `retry_only`: exact but one fast setting). The state's own configuration is replaced by the
//! default's fast settings, so an old state times today's code. Prints the time per task, the
//! final K, the ELBO and the counts. `tasks` above the state's own adds copies of its tasks moved
//! by a seeded offset (a 10-task sequence from the 3-task demo state).

use std::time::Instant;

use ndarray::{Array2, Axis, concatenate};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use stellar_knowledge::{KnowledgeConfig, KnowledgeSpace, MemoVbState, SpaceKind};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let path = args
        .next()
        .ok_or_else(|| anyhow::anyhow!("usage: bench_rounds STATE.json [rounds] [exact]"))?;
    let rounds: usize = args.next().map_or(Ok(10), |a| a.parse())?;
    let mode = args.next().unwrap_or_else(|| "fast".into());
    let want_tasks: Option<usize> = args.next().map(|a| a.parse()).transpose()?;
    let state: MemoVbState = serde_json::from_slice(&std::fs::read(&path)?)?;
    let fast = KnowledgeConfig {
        seed: state.config.seed,
        ..state.config.clone()
    };
    let exact = fast.clone().exact();
    // One knob of the fast path at a time, to say what each buys.
    let cfg = match mode.as_str() {
        "fast" => fast,
        "exact" => exact,
        "elbo_only" => KnowledgeConfig {
            elbo_tol: fast.elbo_tol,
            ..exact
        },
        "retry_only" => KnowledgeConfig {
            birth_retry_change: fast.birth_retry_change,
            ..exact
        },
        other => anyhow::bail!("mode {other}: fast, exact, elbo_only or retry_only"),
    };
    let per_task = cfg.batches;
    let mut tasks: Vec<Array2<f64>> = state
        .batches
        .chunks(per_task)
        .map(|c| {
            let views: Vec<_> = c.iter().map(|b| b.x.view()).collect();
            concatenate(Axis(0), &views)
        })
        .collect::<Result<_, _>>()?;
    // More tasks than the state holds: copies of its tasks moved by a seeded offset (new
    // clusters as far from the old as the state's own tasks are from one another).
    let shift = Normal::new(0.0, 1.0)?;
    let mut srng = StdRng::seed_from_u64(1);
    let held = tasks.len();
    while want_tasks.is_some_and(|n| tasks.len() < n) {
        let off: Vec<f64> = (0..state.d).map(|_| shift.sample(&mut srng)).collect();
        let t = tasks[tasks.len() % held].clone();
        tasks.push(Array2::from_shape_fn(t.dim(), |(i, j)| t[[i, j]] + off[j]));
    }
    println!(
        "{} tasks of {:?} latents, D = {}, {rounds} rounds each, {}",
        tasks.len(),
        tasks.iter().map(|t| t.nrows()).collect::<Vec<_>>(),
        state.d,
        mode
    );
    let mut space = KnowledgeSpace::new(cfg, state.d, SpaceKind::Tasks)?.with_slots(16);
    let drift = Normal::new(0.0, 0.05)?;
    let mut rng = StdRng::seed_from_u64(0);
    let started = Instant::now();
    for (t, x) in tasks.iter().enumerate() {
        let t0 = Instant::now();
        let mut laps = 0;
        for r in 0..rounds {
            let z = if r == 0 {
                x.clone()
            } else {
                x.mapv(|v| v + drift.sample(&mut rng))
            };
            let before = space.memo().history().len();
            space.update(t, (t * 1000 + r) as u64, z.view(), None)?;
            laps += space.memo().history().len() - before;
        }
        println!(
            "task {t}: {:.3} s, {laps} laps, K = {}",
            t0.elapsed().as_secs_f64(),
            space.memo().k()
        );
    }
    let total = started.elapsed().as_secs_f64();
    let memo = space.memo();
    let elbo = memo.elbo().map_or(f64::NAN, |e| e.total);
    let n: Vec<String> = memo.total().n.iter().map(|v| format!("{v:.1}")).collect();
    println!(
        "total {total:.3} s; final K = {}, ELBO = {elbo:.6}, counts [{}]",
        memo.k(),
        n.join(", ")
    );
    Ok(())
}
