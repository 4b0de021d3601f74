//! The knowledge space on its own: tasks arrive one after another as clouds of 10-d latents
//! (no dataset needed: each task's latents are drawn around its own centre), and memoized VB
//! warm-starts from the previous state, keeping old components while births add new ones
//! (the paper's Algorithm 2, knowledge side).
//!
//! Run: `cargo run --release -p stellar --example knowledge_space -- [tasks=5] [latents_per_task=400]`

use ndarray::Array2;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use stellar_knowledge::{KnowledgeConfig, MemoVb};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let tasks: usize = args.next().map_or(Ok(5), |a| a.parse())?;
    let per_task: usize = args.next().map_or(Ok(400), |a| a.parse())?;
    let d = 10;
    let mut rng = StdRng::seed_from_u64(0);
    let noise = Normal::new(0.0, 0.3)?;
    let centre = Normal::new(0.0, 3.0)?;
    let mut memo = MemoVb::new(KnowledgeConfig::default(), d)?;
    for task in 0..tasks {
        let c: Vec<f64> = (0..d).map(|_| centre.sample(&mut rng)).collect();
        let x = Array2::from_shape_fn((per_task, d), |(_, j)| c[j] + noise.sample(&mut rng));
        let started = std::time::Instant::now();
        let laps = memo.warm_start(x.view())?;
        let snap = memo
            .snapshot()
            .ok_or_else(|| anyhow::anyhow!("no components"))?;
        let counts: Vec<String> = snap.counts.iter().map(|n| format!("{n:.0}")).collect();
        println!(
            "task {}: K = {} after {} laps in {:.1} ms; counts [{}]",
            task + 1,
            snap.k,
            laps.len(),
            started.elapsed().as_secs_f64() * 1e3,
            counts.join(", ")
        );
    }
    Ok(())
}
