//! The paper's baselines beside ER, run by the real binary on two Meta-World tasks (scored
//! offline, to stay short): MoDE (routers on the noise embedding), sequential fine-tuning (no
//! replay) and SeqLoRA (adapters merged after each task).
#![allow(clippy::unwrap_used)]

mod common;

use std::collections::HashMap;
use std::path::Path;

use common::{TINY_CONFIG, export_metaworld, ok, s, stellar_with as stellar};

/// A checkpoint's tensors by name.
fn tensors(path: &Path) -> HashMap<String, tch::Tensor> {
    tch::Tensor::read_safetensors(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .into_iter()
        .collect()
}

#[test]
fn mode_seqft_and_seqlora_learn_two_tasks_as_their_definitions_say() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    export_metaworld(&data, &["drawer-close-v3", "reach-v3"], 4);
    let config = dir.path().join("baselines.toml");
    // Rank 2 adapters, so that a rank-16 update could not pass for one.
    std::fs::write(&config, format!("{TINY_CONFIG}[train.lora]\nrank = 2\n")).unwrap();
    let out = dir.path().join("out");
    let text = ok(
        stellar(&[
            "run",
            "--dataset",
            &s(&data),
            "--config",
            &s(&config),
            "--variants",
            "mode,seqft,seqlora",
            "--seeds",
            "0",
            "--out",
            &s(&out),
            "--rerun",
            "none",
            "--eval",
            "offline",
        ]),
        "stellar run of the baselines",
    );
    for slug in ["mode", "seqft", "seqlora"] {
        let r = stellar_report::read_csv(&out.join(format!("R_{slug}_seed0.csv"))).unwrap();
        assert_eq!(r.stages(), 2, "{slug}: {text}");
    }
    let md = std::fs::read_to_string(out.join("metrics.md")).unwrap();
    for label in ["MoDE", "SeqFT", "SeqLoRA"] {
        assert!(md.contains(&format!("| {label} |")), "{md}");
    }

    // MoDE's routers read e_noise alone: their first layer takes one token's width.
    let width = |slug: &str| -> (i64, i64) {
        let t = tensors(&out.join(format!(
            "checkpoints/{slug}_seed0/task_0/policy.safetensors"
        )));
        let router = t["head.block0.router.mlp.l0.weight"].size();
        let noise = t["head.noise_mlp.l0.weight"].size();
        (router[1], noise[0])
    };
    let (mode_in, w) = width("mode");
    assert_eq!(mode_in, w, "MoDE's router input is e_noise alone");
    let (er_like_in, _) = width("seqft");
    assert_eq!(
        er_like_in,
        2 * w,
        "ER's routing (seqft): [e_lang || e_noise]"
    );

    // SeqLoRA: between the tasks only the linear weights moved, each by a low-rank update;
    // biases and norms stayed as the first task left them.
    let t0 = tensors(&out.join("checkpoints/seqlora_seed0/task_0/policy.safetensors"));
    let t1 = tensors(&out.join("checkpoints/seqlora_seed0/task_1/policy.safetensors"));
    let mut moved = 0;
    for (name, before) in &t0 {
        if name.starts_with("ema.") || before.kind() != tch::Kind::Float {
            continue;
        }
        let after = &t1[name];
        let is_linear_weight = name.ends_with(".weight") && before.dim() == 2;
        if !is_linear_weight {
            assert!(
                after.equal(before),
                "{name} changed in SeqLoRA's second task"
            );
            continue;
        }
        let delta = after - before;
        if f64::try_from(delta.abs().max()).unwrap() == 0.0 {
            continue;
        }
        moved += 1;
        let (_, sv, _) = delta.svd(true, false);
        if sv.size()[0] > 2 {
            let (first, third) = (
                f64::try_from(sv.get(0)).unwrap(),
                f64::try_from(sv.get(2)).unwrap(),
            );
            assert!(
                third <= 1e-4 * first,
                "{name}: rank above 2 ({first}, {third})"
            );
        }
    }
    assert!(moved > 0, "no linear weight learned the second task");
    // `stellar config` says what each routes on and replays.
    let cfg = ok(
        stellar(&["config", "--config", &s(&config)]),
        "stellar config",
    );
    for line in [
        "mode        MoDE        routers see e_noise",
        "seqft       SeqFT       routers see [e_lang || e_noise]",
    ] {
        assert!(cfg.contains(line), "{cfg}");
    }
    assert!(cfg.contains("replays nothing (no replay buffer)"), "{cfg}");
}
