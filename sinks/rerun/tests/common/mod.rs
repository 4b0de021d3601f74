//! Shared by the recording tests: the venv's real `rerun` CLI, reading a recording back with
//! it, and one run's worth of logging that touches every entity.
#![allow(clippy::unwrap_used, dead_code)]

use std::path::Path;

use ndarray::Array2;
use stellar_knowledge::{KnowledgeSnapshot, ModelKind, ObsKind};
use stellar_report::SuccessMatrix;
use stellar_rerun::cli::{Entities, RerunCli};
use stellar_rerun::{At, RerunSink};

/// The venv's real `rerun` (rerun-sdk 0.36.3) with its config under `config`.
pub fn rerun_cli(config: &Path) -> RerunCli {
    RerunCli::from_venv(config).unwrap()
}

pub const TASKS: [&str; 2] = ["hammer-v3", "push wall"];
pub const STEPS: u64 = 5;

/// Logs a two-task run touching every entity; returns (entity, archetype column, rows).
pub fn log_run(sink: &RerunSink) -> Vec<(String, &'static str, u64)> {
    let names: Vec<String> = TASKS.iter().map(|s| s.to_string()).collect();
    sink.log_tasks(&names).unwrap();
    let d = 10;
    let snap = KnowledgeSnapshot {
        format: stellar_knowledge::snapshot::SNAPSHOT_FORMAT,
        version: 3,
        model: ModelKind::Dpmm,
        obs: ObsKind::Diag,
        k: 2,
        d,
        counts: vec![6.0, 6.0],
        means: vec![vec![-1.0; d], vec![1.0; d]],
        variances: vec![vec![0.1; d], vec![0.2; d]],
        covariances: None,
        weights: vec![0.5, 0.4],
        elbo: None,
        ids: Vec::new(),
        slots: Vec::new(),
    };
    let latents = Array2::from_shape_fn((12, d), |(i, j)| {
        let s = if i < 6 { -1.0 } else { 1.0 };
        s + 0.05 * ((i * 7 + j * 3) % 5) as f64
    });
    let latent_tasks: Vec<usize> = (0..12).map(|i| usize::from(i >= 6)).collect();
    let mut matrix_rows: Vec<Vec<Option<f64>>> = Vec::new();
    for (task, name) in TASKS.iter().enumerate() {
        for s in 0..STEPS {
            let at = At {
                step: task as u64 * STEPS + s,
                task,
            };
            sink.log_losses(
                at,
                &[("total", 1.0 / (s + 1) as f64), ("sm", 0.5), ("kl", 0.1)],
            )
            .unwrap();
            sink.log_component_count(at, 2).unwrap();
        }
        let at = At {
            step: (task as u64 + 1) * STEPS - 1,
            task,
        };
        sink.log_knowledge(at, latents.view(), &latent_tasks, &snap)
            .unwrap();
        sink.log_expert_usage(at, name, &[0.5, 0.25, 0.25, 0.0])
            .unwrap();
        let chunk = |off: f32| -> Vec<Vec<f32>> {
            (0..4)
                .map(|t| vec![t as f32 * 0.1 + off, -off, 0.5])
                .collect()
        };
        sink.log_action_chunks(
            at,
            name,
            &[chunk(0.0), chunk(0.2)],
            &[chunk(0.1), chunk(0.3)],
        )
        .unwrap();
        let mut row = vec![None; TASKS.len()];
        for (j, cell) in row.iter_mut().enumerate().take(task + 1) {
            *cell = Some(0.2 * (j + 1) as f64);
        }
        matrix_rows.push(row);
        let names: Vec<String> = TASKS.iter().map(|s| s.to_string()).collect();
        let m = SuccessMatrix::new(names, matrix_rows.clone(), "test").unwrap();
        sink.log_success(at, &m).unwrap();
    }
    let n = TASKS.len() as u64;
    vec![
        ("/train/loss/total".into(), "Scalars:scalars", n * STEPS),
        ("/train/loss/sm".into(), "Scalars:scalars", n * STEPS),
        ("/train/loss/kl".into(), "Scalars:scalars", n * STEPS),
        (
            "/knowledge/num_components".into(),
            "Scalars:scalars",
            n * STEPS,
        ),
        ("/knowledge".into(), "AnnotationContext:context", 1),
        ("/knowledge/latents".into(), "Points3D:positions", n),
        ("/knowledge/latents".into(), "Points3D:class_ids", n),
        ("/knowledge/latents".into(), "Points3D:colors", n),
        ("/knowledge/components".into(), "Ellipsoids3D:half_sizes", n),
        (
            "/knowledge/components".into(),
            "Ellipsoids3D:quaternions",
            n,
        ),
        ("/knowledge/components".into(), "Ellipsoids3D:centers", n),
        ("/experts/usage/hammer-v3".into(), "BarChart:values", 1),
        ("/experts/usage/push_wall".into(), "BarChart:values", 1),
        (
            "/actions/hammer-v3/predicted".into(),
            "LineStrips2D:strips",
            1,
        ),
        (
            "/actions/hammer-v3/demonstrated".into(),
            "LineStrips2D:strips",
            1,
        ),
        (
            "/actions/push_wall/predicted".into(),
            "LineStrips2D:strips",
            1,
        ),
        (
            "/actions/push_wall/demonstrated".into(),
            "LineStrips2D:strips",
            1,
        ),
        ("/eval/success_matrix".into(), "Tensor:data", n),
        ("/eval/success/hammer-v3".into(), "Scalars:scalars", n),
        ("/eval/success/push_wall".into(), "Scalars:scalars", 1),
    ]
}

/// Every expected entity is in `found` with its column and its number of rows.
pub fn assert_logged(found: &Entities, expected: &[(String, &'static str, u64)]) {
    for (path, col, rows) in expected {
        let Some(e) = found.get(path) else {
            panic!(
                "{path} missing; the recording has {:?}",
                found.keys().collect::<Vec<_>>()
            );
        };
        assert!(
            e.columns.contains(*col),
            "{path}: no {col} in {:?}",
            e.columns
        );
        assert_eq!(e.rows, *rows, "{path}: rows");
    }
}

/// Every expected entity is present (for polling a live receiver).
pub fn all_present(found: &Entities, expected: &[(String, &'static str, u64)]) -> bool {
    expected.iter().all(|(p, c, rows)| {
        found
            .get(p)
            .is_some_and(|e| e.columns.contains(*c) && e.rows == *rows)
    })
}
