//! `stellar run --resume` on real Meta-World demonstrations: a run killed right after its
//! first checkpoint and resumed ends with exactly the R, model, knowledge space and replay
//! buffer of an uninterrupted run; truncated or foreign checkpoints are refused with errors
//! naming the file and the field.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use stellar::checkpoint::{
    KNOWLEDGE, LATEST, MANIFEST, Manifest, OPTIMIZER, POLICY, REPLAY, SKILLS,
};
use stellar_report::{read_csv, read_losses};
use stellar_sim::{CW10, ExportConfig, export_demos};

/// Tiny sizes; one torch thread so both runs compute in the same order, bit for bit.
fn tiny_config(steps: usize) -> String {
    format!(
        r#"
        preset = "cpu-small"
        [train]
        steps_per_task = {steps}
        batch_size = 8
        n_dp = 5
        n_max = {steps}
        k_know = 64
        torch_threads = 1
        [eval]
        episodes_per_task = 1
        max_steps = 20
        "#
    )
}

fn stellar() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_stellar"));
    // The workspace root, where the binary finds the sim server when STELLAR_SIM_SERVER is unset.
    if let Some(dir) = std::env::var_os("CARGO_MANIFEST_DIR") {
        cmd.current_dir(PathBuf::from(dir).join(".."));
    }
    cmd
}

fn run_args(data: &Path, config: &Path, out: &Path) -> Vec<String> {
    variant_args(data, config, out, "t_stellar")
}

fn variant_args(data: &Path, config: &Path, out: &Path, variant: &str) -> Vec<String> {
    [
        "run",
        "--dataset",
        &data.display().to_string(),
        "--config",
        &config.display().to_string(),
        "--variants",
        variant,
        "--seeds",
        "0",
        "--out",
        &out.display().to_string(),
        "--rerun",
        "none",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn run(args: &[String], extra: &[&str]) -> Output {
    stellar().args(args).args(extra).output().unwrap()
}

fn text(out: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Whether two policy checkpoints hold the same parameters, bit for bit (the files themselves
/// may differ: safetensors writes its metadata map in hash order).
fn same_parameters(a: &Path, b: &Path) -> bool {
    let params = |p: &Path| {
        let policy = stellar_policy::checkpoint::load(p, None).unwrap();
        let mut v: Vec<(String, tch::Tensor)> =
            policy.var_store().variables().into_iter().collect();
        v.sort_by(|x, y| x.0.cmp(&y.0));
        v
    };
    let (pa, pb) = (params(a), params(b));
    pa.len() == pb.len()
        && pa
            .iter()
            .zip(pb.iter())
            .all(|((na, ta), (nb, tb))| na == nb && ta.equal(tb))
}

fn manifest(path: &Path) -> Manifest {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

fn export_two_tasks(data: &Path) {
    let mut export = ExportConfig::cw10(data, 2);
    export.tasks = CW10[..2].iter().map(|s| s.to_string()).collect();
    export_demos(&export, &mut |_| {}).unwrap();
}

#[test]
fn a_killed_run_resumes_to_the_same_results() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("cw2");
    export_two_tasks(&data);
    let config = dir.path().join("tiny.toml");
    std::fs::write(&config, tiny_config(16)).unwrap();
    let ckpt = |out: &Path| out.join("checkpoints").join("t_stellar_seed0");

    // 1. Uninterrupted.
    let full = dir.path().join("full");
    let out = run(&run_args(&data, &config, &full), &[]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(
        std::fs::read_to_string(ckpt(&full).join(LATEST))
            .unwrap()
            .trim(),
        "task_1"
    );

    // 2. The same run, killed as soon as its first checkpoint is complete.
    let part = dir.path().join("part");
    let mut child = stellar()
        .args(run_args(&data, &config, &part))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while !ckpt(&part).join(LATEST).exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before its first checkpoint"
        );
        assert!(
            started.elapsed() < Duration::from_secs(900),
            "no checkpoint"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let finished_early = child.try_wait().unwrap().is_some();
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!finished_early, "the run finished before it was killed");
    assert_eq!(
        std::fs::read_to_string(ckpt(&part).join(LATEST))
            .unwrap()
            .trim(),
        "task_0",
        "killed during task 2"
    );
    assert!(!part.join("R_t_stellar_seed0.csv").exists());
    let corrupt = dir.path().join("corrupt");
    let foreign = dir.path().join("foreign");
    copy_dir(&part.join("checkpoints"), &corrupt.join("checkpoints"));
    copy_dir(&part.join("checkpoints"), &foreign.join("checkpoints"));

    // 3. Resumed: task 1 is not learned again, and everything ends as in the full run.
    let out = run(&run_args(&data, &config, &part), &["--resume"]);
    let log = text(&out);
    assert!(out.status.success(), "{log}");
    assert!(log.contains("resuming from"), "{log}");
    assert!(log.contains("1 of 2 tasks done"), "{log}");
    let r_full = read_csv(&full.join("R_t_stellar_seed0.csv")).unwrap();
    let r_part = read_csv(&part.join("R_t_stellar_seed0.csv")).unwrap();
    assert_eq!(r_part, r_full);
    assert_eq!(r_full.stages(), 2);
    // The state after both tasks is the same, bit for bit, and so was the state after task 1
    // (the killed run's checkpoint, kept in `corrupt` before it is damaged below).
    for (a, b, stage) in [(&full, &part, "task_1"), (&full, &corrupt, "task_0")] {
        let (a, b) = (ckpt(a).join(stage), ckpt(b).join(stage));
        assert!(
            same_parameters(&a.join(POLICY), &b.join(POLICY)),
            "{stage}: policy differs"
        );
        for file in [KNOWLEDGE, REPLAY] {
            let same = std::fs::read(a.join(file)).unwrap() == std::fs::read(b.join(file)).unwrap();
            assert!(
                same,
                "{stage}/{file} differs between the full and the resumed run"
            );
        }
        let (ma, mb) = (manifest(&a.join(MANIFEST)), manifest(&b.join(MANIFEST)));
        assert_eq!(ma.run, mb.run);
        assert_eq!(ma.rows, mb.rows);
        assert_eq!(ma.files[KNOWLEDGE], mb.files[KNOWLEDGE]);
        assert_eq!(ma.files[REPLAY], mb.files[REPLAY]);
    }
    // Every step's losses, in order, once: the resumed run's log is the uninterrupted one's.
    let losses = "losses_t_stellar_seed0.csv";
    let rows = read_losses(&full.join(losses)).unwrap();
    let at: Vec<(usize, usize)> = rows.iter().map(|r| (r.stage, r.step)).collect();
    let expected: Vec<(usize, usize)> = (0..2).flat_map(|t| (0..16).map(move |i| (t, i))).collect();
    assert_eq!(at, expected);
    assert!(rows.iter().all(|r| r.total.is_finite() && r.total > 0.0));
    assert!(
        rows.iter().all(|r| r.components.is_some()),
        "T-Stellar logs K"
    );
    assert_eq!(
        std::fs::read(part.join(losses)).unwrap(),
        std::fs::read(full.join(losses)).unwrap()
    );
    let png = std::fs::read(full.join("losses_t_stellar_seed0.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let m = manifest(&ckpt(&part).join("task_1").join(MANIFEST));
    assert_eq!(m.tasks_done, 2);
    assert_eq!(m.rows.len(), 2);
    assert_eq!(m.rows[1].len(), 2);

    // 4. A truncated model file is refused before anything is learned, naming the file.
    let policy = ckpt(&corrupt).join("task_0").join(POLICY);
    let bytes = std::fs::read(&policy).unwrap();
    std::fs::write(&policy, &bytes[..bytes.len() / 2]).unwrap();
    let out = run(&run_args(&data, &config, &corrupt), &["--resume"]);
    let log = text(&out);
    assert!(!out.status.success(), "{log}");
    assert!(
        log.contains(POLICY) && log.contains("truncated") && log.contains("files.policy"),
        "{log}"
    );
    assert!(!corrupt.join("R_t_stellar_seed0.csv").exists());

    // 5. A checkpoint of another configuration is refused, naming the manifest and field.
    let other = dir.path().join("other.toml");
    std::fs::write(&other, tiny_config(17)).unwrap();
    let out = run(&run_args(&data, &other, &foreign), &["--resume"]);
    let log = text(&out);
    assert!(!out.status.success(), "{log}");
    assert!(
        log.contains(MANIFEST) && log.contains("`run.config_hash`"),
        "{log}"
    );

    // 6. A broken `latest` pointer is an error naming it, not a silent fresh start.
    std::fs::write(ckpt(&foreign).join(LATEST), "garbage\n").unwrap();
    let out = run(&run_args(&data, &config, &foreign), &["--resume"]);
    let log = text(&out);
    assert!(!out.status.success(), "{log}");
    assert!(log.contains(LATEST) && log.contains("garbage"), "{log}");
}

#[test]
fn ts_stellar_resumes_with_its_skill_space() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("cw2");
    export_two_tasks(&data);
    let config = dir.path().join("tiny.toml");
    std::fs::write(&config, tiny_config(12)).unwrap();
    let ckpt = |out: &Path| out.join("checkpoints").join("ts_stellar_seed0");

    let full = dir.path().join("full");
    let out = run(&variant_args(&data, &config, &full, "ts_stellar"), &[]);
    assert!(out.status.success(), "{}", text(&out));
    // Task 2's checkpoint holds both tasks' skill groups.
    let skills: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ckpt(&full).join("task_1").join(SKILLS)).unwrap())
            .unwrap();
    let groups = skills["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 2, "{skills}");

    // The state after task 1 only, as a run stopped at that boundary leaves it.
    let part = dir.path().join("part");
    std::fs::create_dir_all(ckpt(&part)).unwrap();
    copy_dir(&ckpt(&full).join("task_0"), &ckpt(&part).join("task_0"));
    std::fs::write(ckpt(&part).join(LATEST), "task_0\n").unwrap();
    // Recorded for Rerun this time: the resumed recording has both rows of R.
    let rrd = part.join("stellar.rrd");
    let mut args = variant_args(&data, &config, &part, "ts_stellar");
    *args.last_mut().unwrap() = rrd.display().to_string();
    let out = run(&args, &["--resume"]);
    let log = text(&out);
    assert!(out.status.success(), "{log}");
    assert!(log.contains("1 of 2 tasks done"), "{log}");
    let rerun = stellar_rerun::cli::RerunCli::from_venv(dir.path().join("rerun-config")).unwrap();
    rerun.verify(&rrd).unwrap();
    let found = rerun.entities(&rrd).unwrap();
    assert_eq!(found["/eval/success_matrix"].rows, 2, "{found:?}");
    assert_eq!(
        found["/train/loss/total"].rows, 12,
        "only task 2 is trained again"
    );
    assert_eq!(
        read_csv(&part.join("R_ts_stellar_seed0.csv")).unwrap(),
        read_csv(&full.join("R_ts_stellar_seed0.csv")).unwrap()
    );
    let (a, b) = (ckpt(&full).join("task_1"), ckpt(&part).join("task_1"));
    assert!(
        same_parameters(&a.join(POLICY), &b.join(POLICY)),
        "policy differs"
    );
    for file in [KNOWLEDGE, SKILLS, REPLAY] {
        assert!(
            std::fs::read(a.join(file)).unwrap() == std::fs::read(b.join(file)).unwrap(),
            "task_1/{file} differs between the full and the resumed run"
        );
    }

    // A truncated skill state is refused before anything is learned, naming the file.
    let broken = dir.path().join("broken");
    std::fs::create_dir_all(ckpt(&broken)).unwrap();
    copy_dir(&ckpt(&full).join("task_0"), &ckpt(&broken).join("task_0"));
    std::fs::write(ckpt(&broken).join(LATEST), "task_0\n").unwrap();
    let skills_file = ckpt(&broken).join("task_0").join(SKILLS);
    let bytes = std::fs::read(&skills_file).unwrap();
    std::fs::write(&skills_file, &bytes[..bytes.len() / 2]).unwrap();
    let out = run(
        &variant_args(&data, &config, &broken, "ts_stellar"),
        &["--resume"],
    );
    let log = text(&out);
    assert!(!out.status.success(), "{log}");
    assert!(log.contains(SKILLS) && log.contains("truncated"), "{log}");
    assert!(!broken.join("R_ts_stellar_seed0.csv").exists());
}

/// A run aborted at a named crash point (`STELLAR_CRASH_AT`) during its second task
/// (mid-training, mid-evaluation, mid-checkpoint-write) resumes from the last complete
/// checkpoint, which is one taken inside the task (`train.checkpoint_every`: asserted), to
/// the R and weights of an uninterrupted run. Each variant's state is covered: T-Stellar's
/// knowledge space, TS-Stellar's skills, ER's none.
#[test]
fn runs_aborted_at_named_crash_points_resume_inside_the_task_to_the_same_results() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("cw2");
    export_two_tasks(&data);
    let config = dir.path().join("tiny.toml");
    let steps = 12;
    // Checkpoints before steps 4 and 8 of each task; knowledge updates after steps 0, 5, 10.
    let toml = tiny_config(steps).replace("[eval]", "checkpoint_every = 4\n        [eval]");
    std::fs::write(&config, toml).unwrap();
    // Checkpoints written, in order: in_task_0_step_4, in_task_0_step_8, task_0,
    // in_task_1_step_4 (the 4th), in_task_1_step_8 (5th), task_1 (6th). The sink writes them
    // while training goes on, so a crash a step or two after one may come before it is on
    // disk: where that can happen the case names only the task, else the exact folder.
    let cases = [
        (
            "t_stellar",
            format!("train-step@{}", steps + 12),
            "in_task_1_step_",
        ),
        (
            "t_stellar",
            "evaluate-task@2".to_string(),
            "in_task_1_step_",
        ),
        (
            "t_stellar",
            "checkpoint-before-rename@5".to_string(),
            "in_task_1_step_4",
        ),
        (
            "ts_stellar",
            format!("train-step@{}", steps + 7),
            "in_task_1_step_",
        ),
        ("er", "evaluate-task@2".to_string(), "in_task_1_step_"),
    ];
    let mut full_runs = std::collections::BTreeMap::new();
    for (variant, point, expected) in cases {
        let ckpt = |out: &Path| out.join("checkpoints").join(format!("{variant}_seed0"));
        let r_file = format!("R_{variant}_seed0.csv");
        let full = full_runs
            .entry(variant)
            .or_insert_with(|| {
                let full = dir.path().join(format!("full-{variant}"));
                let out = run(&variant_args(&data, &config, &full, variant), &[]);
                assert!(out.status.success(), "{}", text(&out));
                // Superseded checkpoints inside a task are removed once the task's is written.
                let left: Vec<String> = std::fs::read_dir(ckpt(&full))
                    .unwrap()
                    .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                    .filter(|n| !n.starts_with('.'))
                    .collect();
                let mut left = left;
                left.sort();
                assert_eq!(left, ["latest", "task_0", "task_1"], "{variant}");
                full
            })
            .clone();
        let r_full = read_csv(&full.join(&r_file)).unwrap();
        let part = dir
            .path()
            .join(format!("part-{variant}-{}", point.replace('@', "-")));
        let crashed = stellar()
            .args(variant_args(&data, &config, &part, variant))
            .env("STELLAR_CRASH_AT", &point)
            .output()
            .unwrap();
        assert!(
            !crashed.status.success(),
            "{variant} {point}: the run was not aborted"
        );
        assert!(
            text(&crashed).contains(&format!(
                "crash point `{}`",
                point.split('@').next().unwrap()
            )),
            "{variant} {point}: {}",
            text(&crashed)
        );
        let latest = std::fs::read_to_string(ckpt(&part).join(LATEST)).unwrap();
        let latest = latest.trim();
        assert!(
            latest == expected || (expected.ends_with('_') && latest.starts_with(expected)),
            "{variant} {point}: the last complete checkpoint is {latest}, not {expected}"
        );
        eprintln!("{variant} {point}: resumes from {latest}");
        let inside = ckpt(&part).join(latest);
        let m = manifest(&inside.join(MANIFEST));
        let in_task = m.in_task.as_ref().unwrap();
        assert_eq!((m.tasks_done, in_task.stage), (1, 1), "{variant} {point}");
        assert!(m.files.contains_key(OPTIMIZER), "{variant} {point}");
        assert_eq!(
            m.files.contains_key(KNOWLEDGE),
            variant != "er",
            "{variant} {point}"
        );
        assert!(
            !ckpt(&part).join("task_1").exists(),
            "{variant} {point}: no second task checkpoint"
        );
        assert!(!part.join(&r_file).exists());
        // A copy to damage below (the resume removes the checkpoint once it is superseded).
        let broken = dir
            .path()
            .join(format!("broken-{variant}-{}", point.replace('@', "-")));
        std::fs::create_dir_all(ckpt(&broken)).unwrap();
        copy_dir(&ckpt(&full).join("task_0"), &ckpt(&broken).join("task_0"));
        copy_dir(&inside, &ckpt(&broken).join(latest));
        std::fs::write(ckpt(&broken).join(LATEST), format!("{latest}\n")).unwrap();
        let resumed = run(&variant_args(&data, &config, &part, variant), &["--resume"]);
        let log = text(&resumed);
        assert!(resumed.status.success(), "{variant} {point}: {log}");
        let step = in_task.progress.next_step;
        assert!(
            log.contains(&format!("1 of 2 tasks done, inside task 2 at step {step}")),
            "{variant} {point}: {log}"
        );
        assert_eq!(
            read_csv(&part.join(&r_file)).unwrap(),
            r_full,
            "{variant} {point}"
        );
        // The loss log, cut back to the checkpoint and continued, is the uninterrupted run's.
        let losses = format!("losses_{variant}_seed0.csv");
        assert_eq!(
            std::fs::read_to_string(part.join(&losses)).unwrap(),
            std::fs::read_to_string(full.join(&losses)).unwrap(),
            "{variant} {point}: the loss log differs from the uninterrupted run's"
        );
        let (a, b) = (ckpt(&full).join("task_1"), ckpt(&part).join("task_1"));
        assert!(
            same_parameters(&a.join(POLICY), &b.join(POLICY)),
            "{variant} {point}: the policy differs from the uninterrupted run's"
        );
        let files: &[&str] = match variant {
            "er" => &[REPLAY],
            "ts_stellar" => &[KNOWLEDGE, SKILLS, REPLAY],
            _ => &[KNOWLEDGE, REPLAY],
        };
        for file in files {
            assert!(
                std::fs::read(a.join(file)).unwrap() == std::fs::read(b.join(file)).unwrap(),
                "{variant} {point}: task_1/{file} differs from the uninterrupted run's"
            );
        }
        // The copy with a damaged optimiser state is refused, naming the file.
        let opt = ckpt(&broken).join(latest).join(OPTIMIZER);
        let bytes = std::fs::read(&opt).unwrap();
        std::fs::write(&opt, &bytes[..bytes.len() - 7]).unwrap();
        let out = run(
            &variant_args(&data, &config, &broken, variant),
            &["--resume"],
        );
        let log = text(&out);
        assert!(!out.status.success(), "{log}");
        assert!(
            log.contains(OPTIMIZER) && log.contains("truncated"),
            "{log}"
        );
    }
}
