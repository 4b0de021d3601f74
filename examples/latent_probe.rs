//! Does the VAE separate the tasks, and does the knowledge space see it? Trains T-Stellar task
//! after task (no evaluation) and, after each task, encodes samples of every task seen so far
//! with the current VAE and prints:
//! - the Fisher ratio tr(S_between) / tr(S_within) of the latents grouped by task (posterior
//!   means and posterior samples): well above 1 means the tasks are separated;
//! - the trainer's knowledge space (K, weights) and a fresh memoVB DPMM fitted to the pooled
//!   latents of all seen tasks with the same hyperparameters (K and purity w.r.t. tasks).
//!
//! - the mean router probability of each expert per task, and the mean total-variation distance
//!   between two tasks' expert usage (0: routing ignores the task; 1: disjoint experts);
//! - how far the routing moves when a sample's e_know, or its e_lang, is replaced by another
//!   task's (mean TV distance): whether the router uses the knowledge token at all.
//!
//! This is the tool behind docs/RESULTS.md's collapse analysis.
//!
//! Run: `cargo run --release -p stellar --example latent_probe -- DATASET CONFIG_OR_PRESET TASKS [VARIANT]`

use std::path::PathBuf;

use anyhow::Context;
use ndarray::{Array1, Array2, Axis};
use stellar::config::StellarConfig;
use stellar::setup::{data_spec, knowledge_config, policy_config, trainer_config};
use stellar_knowledge::MemoVb;
use stellar_lerobot::LeRobotDataset;
use stellar_replay::{ChunkSample, chunk_samples};
use stellar_trainer::ContinualTrainer;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (dataset, config, tasks, variant) = match args.as_slice() {
        [d, c, t] => (d, c, t, "t_stellar"),
        [d, c, t, v] => (d, c, t, v.as_str()),
        _ => anyhow::bail!("usage: latent_probe DATASET CONFIG_OR_PRESET TASKS [VARIANT]"),
    };
    let dataset = PathBuf::from(dataset);
    let mut cfg = if std::path::Path::new(config).is_file() {
        StellarConfig::from_file(std::path::Path::new(config))?
    } else {
        StellarConfig::preset(config)?
    };
    cfg.variant = stellar::commands::run::parse_variant(variant).map_err(anyhow::Error::msg)?;
    let n_tasks: usize = tasks.parse().context("TASKS")?;
    tch::set_num_threads(cfg.train.torch_threads.max(1) as i32);

    let ds = LeRobotDataset::open(&dataset)?;
    let data = data_spec(ds.spec())?;
    let all_tasks = ds.spec().tasks.clone();
    let text = stellar_policy::MiniLm::from_dir(
        &stellar_policy::text::minilm_model_dir()?,
        tch::Device::Cpu,
    )?;
    let mut trainer = ContinualTrainer::new(
        policy_config(&cfg, data),
        knowledge_config(&cfg),
        text,
        trainer_config(&cfg),
    )?;
    let mut per_task: Vec<Vec<ChunkSample>> = Vec::new();
    for task in all_tasks.iter().take(n_tasks) {
        let mut samples = Vec::new();
        for (p, meta) in ds.episodes().iter().enumerate() {
            if meta.tasks.contains(&task.instruction) {
                samples.extend(chunk_samples(
                    &ds.read_episode(p)?,
                    cfg.model.chunk as usize,
                )?);
            }
        }
        let started = std::time::Instant::now();
        let log = trainer.learn_task(task, &samples, &mut |_| {})?;
        per_task.push(samples);
        let name = task
            .name
            .clone()
            .unwrap_or_else(|| task.instruction.clone());
        println!(
            "## after task {} ({name}): {} steps in {:.0} s, loss {:.3} (sm {:.3}, kl {:.3}), knowledge updates {:.2} s",
            task.index,
            log.steps,
            started.elapsed().as_secs_f64(),
            log.final_loss.total,
            log.final_loss.sm,
            log.final_loss.kl,
            log.knowledge_time.as_secs_f64()
        );
        if let Some(ks) = trainer.knowledge()
            && let Some(s) = ks.snapshot()
        {
            let w: Vec<String> = s.weights.iter().map(|w| format!("{w:.2}")).collect();
            println!(
                "trainer knowledge space: K = {} weights [{}]",
                ks.k(),
                w.join(", ")
            );
        }
        // The same number of probe samples per task, evenly spaced through its samples.
        let probe: Vec<&ChunkSample> = per_task
            .iter()
            .flat_map(|s| {
                let step = (s.len() / 200).max(1);
                s.iter().step_by(step).take(200)
            })
            .collect();
        let labels: Vec<usize> = probe.iter().map(|s| s.task.index).collect();
        let mut usages: Vec<Vec<f64>> = Vec::new();
        let few: Vec<Vec<&ChunkSample>> = per_task
            .iter()
            .map(|samples| {
                samples
                    .iter()
                    .step_by((samples.len() / 64).max(1))
                    .take(64)
                    .collect()
            })
            .collect();
        for samples in &few {
            usages.push(trainer.inspect(samples, 0)?.expert_usage);
        }
        // Does the router use e_know, or is the instruction enough? Swap each token between
        // every ordered pair of seen tasks and see how far the routing moves.
        let (mut by_know, mut by_lang, mut by_noise, mut pairs) = (0.0, 0.0, 0.0, 0.0);
        for a in 0..few.len() {
            for b in (0..few.len()).filter(|&b| b != a) {
                let n = few[a].len().min(few[b].len());
                if let Some(r) = trainer.routing_sensitivity(&few[a][..n], &few[b][..n])? {
                    by_know += r.know;
                    by_lang += r.lang;
                    by_noise += r.noise;
                    pairs += 1.0;
                }
            }
        }
        // The control: e_know swapped between two halves of the same task's samples (the
        // same instruction; only the per-sample latents differ), near 0 if the routing
        // follows the task rather than the sample.
        let (mut same_know, mut same) = (0.0, 0.0_f64);
        for samples in &few {
            let (even, odd): (Vec<_>, Vec<_>) =
                samples.iter().enumerate().partition(|(i, _)| i % 2 == 0);
            let n = even.len().min(odd.len());
            let even: Vec<&ChunkSample> = even.into_iter().map(|(_, s)| *s).take(n).collect();
            let odd: Vec<&ChunkSample> = odd.into_iter().map(|(_, s)| *s).take(n).collect();
            if n > 0
                && let Some(r) = trainer.routing_sensitivity(&even, &odd)?
            {
                same_know += r.know;
                same += 1.0;
            }
        }
        if pairs > 0.0 {
            println!(
                "routing moves (mean TV over {pairs} task pairs) when e_know is swapped: {:.3}, when e_lang is swapped: {:.3}; between two noise levels: {:.3}; e_know swapped within a task: {:.3}",
                by_know / pairs,
                by_lang / pairs,
                by_noise / pairs,
                same_know / same.max(1.0)
            );
        }
        let shown: Vec<String> = usages
            .iter()
            .map(|u| {
                format!(
                    "[{}]",
                    u.iter()
                        .map(|p| format!("{p:.2}"))
                        .collect::<Vec<_>>()
                        .join(" ")
                )
            })
            .collect();
        let mut tv = Vec::new();
        for a in 0..usages.len() {
            for b in a + 1..usages.len() {
                tv.push(
                    0.5 * usages[a]
                        .iter()
                        .zip(&usages[b])
                        .map(|(x, y)| (x - y).abs())
                        .sum::<f64>(),
                );
            }
        }
        println!(
            "expert usage per task: {}; mean TV distance between tasks {:.3}",
            shown.join(" "),
            tv.iter().sum::<f64>() / tv.len().max(1) as f64
        );
        if trainer.knowledge().is_none() {
            continue;
        }
        for sample in [false, true] {
            let z = trainer.encode_latents(&probe, 0, sample)?;
            let (between, within) = scatter(&z, &labels);
            let mut fresh = MemoVb::new(knowledge_config(&cfg), z.ncols())?;
            fresh.warm_start(z.view())?;
            let purity = fresh
                .snapshot()
                .map(|_| purity(&fresh, &z, &labels))
                .unwrap_or(0.0);
            println!(
                "{}: Fisher ratio {:.2} (between {:.4}, within {:.4}, mean |z| {:.3}); fresh DPMM K = {}, purity {:.2}",
                if sample {
                    "posterior samples"
                } else {
                    "posterior means  "
                },
                between / within.max(1e-12),
                between,
                within,
                z.mapv(|v| v * v)
                    .sum_axis(Axis(1))
                    .mapv(f64::sqrt)
                    .mean()
                    .unwrap_or(0.0),
                fresh.k(),
                purity
            );
        }
    }
    expert_map(&mut trainer, &per_task, &all_tasks)
}

/// The paper's expert-activation picture after the last task: 64 samples of every task, each
/// sample's routing (every block's router probabilities over the sampling noise levels) mapped
/// to 2-D by t-SNE, coloured by task; written to `$PROBE_OUT` (default `runs/probe`) as
/// `expert_tsne.png` and `expert_tsne.rrd` (entity `experts/map`).
fn expert_map<E: stellar_policy::TextEncoder>(
    trainer: &mut ContinualTrainer<E>,
    per_task: &[Vec<ChunkSample>],
    all_tasks: &[stellar_data::Task],
) -> anyhow::Result<()> {
    let out =
        std::env::var_os("PROBE_OUT").map_or_else(|| PathBuf::from("runs/probe"), PathBuf::from);
    std::fs::create_dir_all(&out)?;
    let (mut activations, mut groups) = (Vec::new(), Vec::new());
    for (t, samples) in per_task.iter().enumerate() {
        let few: Vec<&ChunkSample> = samples
            .iter()
            .step_by((samples.len() / 64).max(1))
            .take(64)
            .collect();
        for a in trainer.expert_activations(&few)? {
            activations.push(a);
            groups.push(t);
        }
    }
    let (map, kl) = stellar_report::tsne(&activations, &stellar_report::TsneConfig::default())?;
    let names: Vec<String> = all_tasks
        .iter()
        .take(per_task.len())
        .map(stellar::rerun_log::task_name)
        .collect();
    let png = out.join("expert_tsne.png");
    stellar_report::plot_embedding(
        &map,
        &groups,
        &names,
        "Expert activations after the last task (t-SNE)",
        &png,
    )?;
    let rrd = out.join("expert_tsne.rrd");
    let sink = stellar_rerun::RerunSink::open(
        &stellar_rerun::SinkTarget::File(rrd.clone()),
        "expert activations",
    )?;
    sink.log_tasks(&names)?;
    let at = stellar_rerun::At {
        step: 0,
        task: per_task.len().saturating_sub(1),
    };
    sink.log_expert_map(at, &map, &groups)?;
    sink.close()?;
    println!(
        "expert activations: t-SNE of {} samples (KL {kl:.3}): {} and {}",
        activations.len(),
        png.display(),
        rrd.display()
    );
    Ok(())
}

/// Traces of the between-group and within-group scatter, per point.
fn scatter(z: &Array2<f64>, labels: &[usize]) -> (f64, f64) {
    let n = z.nrows() as f64;
    let mean: Array1<f64> = z
        .mean_axis(Axis(0))
        .unwrap_or_else(|| Array1::zeros(z.ncols()));
    let mut groups: Vec<usize> = labels.to_vec();
    groups.sort_unstable();
    groups.dedup();
    let (mut between, mut within) = (0.0, 0.0);
    for g in groups {
        let rows: Vec<usize> = (0..z.nrows()).filter(|&i| labels[i] == g).collect();
        let zg = z.select(Axis(0), &rows);
        let mg = zg.mean_axis(Axis(0)).unwrap_or_else(|| mean.clone());
        between += rows.len() as f64 * (&mg - &mean).mapv(|v| v * v).sum();
        within += (&zg - &mg).mapv(|v| v * v).sum();
    }
    (between / n, within / n)
}

/// Fraction of points whose hard component's majority task is their own task.
fn purity(ks: &MemoVb, z: &Array2<f64>, labels: &[usize]) -> f64 {
    let Some(model) = ks.model() else {
        return 0.0;
    };
    let Ok(resp) = model.local_step(z.view()) else {
        return 0.0;
    };
    let hard: Vec<usize> = resp
        .rows()
        .into_iter()
        .map(|r| {
            r.iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map_or(0, |(k, _)| k)
        })
        .collect();
    let mut correct = 0usize;
    for k in 0..resp.ncols() {
        let members: Vec<usize> = (0..hard.len()).filter(|&i| hard[i] == k).collect();
        let mut counts = std::collections::BTreeMap::new();
        for &i in &members {
            *counts.entry(labels[i]).or_insert(0usize) += 1;
        }
        correct += counts.values().max().copied().unwrap_or(0);
    }
    correct as f64 / hard.len().max(1) as f64
}
