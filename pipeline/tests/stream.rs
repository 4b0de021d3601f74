//! An open task stream and a continued run learn exactly what a batch run learns.
//!
//! Four Meta-World tasks arrive one at a time: a writer process appends each task's scripted
//! demonstrations to the dataset (`stellar export --append`) while `stellar run --follow`
//! learns them as they complete, and `stellar close --end` ends the stream. The batch run on
//! the finished dataset (on 1 and on 2 workers), the followed run, and a 2-task run continued
//! with the other 2 tasks (`stellar continue`) end with the same R (not all zeros), the same
//! policy weights and replay buffer (tensor digests), the same knowledge space and the same
//! loss log, byte for byte; so do a followed run killed after its second task and resumed (`--follow --resume`)
//! and the batch run on a timely cluster of 2 processes on loopback, to which both processes
//! contributed memo_stats summaries. A cluster that loses a peer ends with an error; one whose
//! peer is told to stop (SIGTERM) stops as a whole, at a checkpoint.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{ok, s, stellar};

/// Tasks a briefly trained state-only policy already solves sometimes, so R is not all zeros.
const TASKS: [&str; 4] = [
    "drawer-close-v3",
    "reach-v3",
    "button-press-topdown-v3",
    "window-close-v3",
];
const EPISODES: usize = 3;

fn config(dir: &Path) -> PathBuf {
    common::small_learner(dir, "stream.toml", "episodes_per_task = 3\nmax_steps = 100")
}

fn export(dataset: &Path, tasks: &[&str], append: bool) {
    let mut cmd = stellar();
    cmd.args(["export", "--no-images", "--tasks", &tasks.join(",")])
        .args([
            "--episodes-per-task",
            &EPISODES.to_string(),
            "--out",
            &s(dataset),
        ]);
    if append {
        cmd.arg("--append");
    }
    ok(cmd.output().unwrap(), "stellar export");
}

fn run(dataset: &Path, config: &Path, out: &Path, extra: &[&str]) -> Command {
    run_variant(dataset, config, out, "t_stellar", extra)
}

fn run_variant(
    dataset: &Path,
    config: &Path,
    out: &Path,
    variant: &str,
    extra: &[&str],
) -> Command {
    let mut cmd = stellar();
    cmd.args(["run", "--dataset", &s(dataset), "--config", &s(config)])
        .args(["--variants", variant, "--seeds", "0", "--out", &s(out)])
        .args(["--rerun", "none"])
        .args(extra);
    cmd
}

fn wait(mut child: Child, limit: Duration, what: &str) -> Output {
    let started = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "{what} did not finish in {limit:?}:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// A loopback port nobody listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// (process, slices) from a run's "memo_stats summaries from process 0: N slices (M points),
/// process 1: ..." line.
fn summarized(log: &str) -> Vec<(usize, u64)> {
    let line = log
        .lines()
        .find_map(|l| l.split_once("memo_stats summaries from ").map(|(_, r)| r))
        .unwrap_or_else(|| panic!("no memo_stats line in:\n{log}"));
    let (processes, _) = line.split_once("; by worker").unwrap();
    processes
        .split(", ")
        .map(|p| {
            let (name, rest) = p.split_once(": ").unwrap();
            let process = name.trim_start_matches("process ").parse().unwrap();
            (process, rest.split(' ').next().unwrap().parse().unwrap())
        })
        .collect()
}

/// What must agree: R, the last checkpoint's tensors and knowledge space, and the loss log.
#[derive(Debug, PartialEq)]
struct Learned {
    r: String,
    tensors: String,
    knowledge: Vec<u8>,
    losses: String,
}

fn learned(out: &Path) -> Learned {
    let run = out.join("checkpoints/t_stellar_seed0");
    let last = run.join(std::fs::read_to_string(run.join("latest")).unwrap().trim());
    let digest = Command::new("python3")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/python/tensor_digest.py"))
        .args(["policy.safetensors", "replay.safetensors"])
        .current_dir(&last)
        .output()
        .unwrap();
    Learned {
        r: std::fs::read_to_string(out.join("R_t_stellar_seed0.csv")).unwrap(),
        tensors: ok(digest, "tensor_digest.py"),
        knowledge: std::fs::read(last.join("knowledge.json")).unwrap(),
        losses: std::fs::read_to_string(out.join("losses_t_stellar_seed0.csv")).unwrap(),
    }
}

#[test]
fn a_followed_stream_and_a_continued_run_learn_what_a_batch_run_learns() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let grow = dir.path().join("grow");

    // The open stream: the learner follows the dataset while a writer appends to it.
    let followed = dir.path().join("followed");
    let follower = run(
        &grow,
        &cfg,
        &followed,
        &["--follow", "--episodes-per-task", "3"],
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    for (i, task) in TASKS.iter().enumerate() {
        export(&grow, &[task], i > 0);
    }
    ok(
        stellar()
            .args(["close", "--dataset", &s(&grow), "--end"])
            .output()
            .unwrap(),
        "stellar close",
    );
    let log = ok(
        wait(follower, Duration::from_secs(900), "run --follow"),
        "run --follow",
    );
    assert!(log.contains("learned"), "{log}");

    // The batch run on the finished dataset, on 1 and 2 workers.
    let batch = dir.path().join("batch");
    ok(run(&grow, &cfg, &batch, &[]).output().unwrap(), "batch run");
    let batch2 = dir.path().join("batch2");
    let log = ok(
        run(&grow, &cfg, &batch2, &["-w", "2"]).output().unwrap(),
        "batch run -w 2",
    );
    let by_process = summarized(&log);
    assert_eq!(by_process.len(), 1, "{log}");

    // The batch run on a timely cluster of 2 processes on loopback (1 worker each): process 1
    // reads and encodes its shard and summarises its slices of the memoVB batches; process 0
    // trains and alone writes its report folder.
    let cluster = dir.path().join("cluster");
    let peer_out = dir.path().join("peer");
    let hosts = dir.path().join("hosts");
    std::fs::write(
        &hosts,
        format!(
            "# process 0, then 1\n127.0.0.1:{}\n127.0.0.1:{}\n",
            free_port(),
            free_port()
        ),
    )
    .unwrap();
    let cluster_flags =
        |p: &'static str| ["-n", "2", "-p", p, "--hostfile", hosts.to_str().unwrap()];
    let peer = run(&grow, &cfg, &peer_out, &cluster_flags("1"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lead_log = ok(
        run(&grow, &cfg, &cluster, &cluster_flags("0"))
            .output()
            .unwrap(),
        "cluster process 0",
    );
    let peer_log = ok(
        wait(peer, Duration::from_secs(300), "cluster process 1"),
        "cluster process 1",
    );
    assert!(peer_log.contains("process 1 of 2"), "{peer_log}");
    assert!(!peer_out.exists(), "process 1 wrote a report folder");
    let by_process = summarized(&lead_log);
    assert_eq!(
        by_process.len(),
        2,
        "both processes contributed: {lead_log}"
    );
    assert!(
        by_process.iter().all(|&(_, slices)| slices > 0),
        "{lead_log}"
    );

    // The same cluster following the (now ended) stream, as `stellar serve`'s learner and its
    // peers do: worker 0 decides each task as it completes and every process feeds it. An open
    // stream needs an explicit evaluation mode on every process.
    let follow_flags = |p: &'static str| {
        let mut f = cluster_flags(p).to_vec();
        f.extend(["--follow", "--episodes-per-task", "3"]);
        f
    };
    let refused = run(
        &grow,
        &cfg,
        &dir.path().join("refused-auto"),
        &follow_flags("0"),
    )
    .output()
    .unwrap();
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("--eval") && err.contains("auto"), "{err}");
    let followed_cluster = dir.path().join("followed-cluster");
    let with_eval = |p: &'static str| {
        let mut f = follow_flags(p);
        f.extend(["--eval", "sim"]);
        f
    };
    let peer = run(&grow, &cfg, &peer_out, &with_eval("1"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lead_log = ok(
        run(&grow, &cfg, &followed_cluster, &with_eval("0"))
            .output()
            .unwrap(),
        "followed cluster, process 0",
    );
    ok(
        wait(
            peer,
            Duration::from_secs(300),
            "followed cluster, process 1",
        ),
        "followed cluster, process 1",
    );
    assert!(!peer_out.exists(), "process 1 wrote a report folder");
    assert_eq!(summarized(&lead_log).len(), 2, "{lead_log}");

    // A followed run killed (SIGKILL) after its second task, then `--follow --resume`: it
    // goes on from the checkpoint, as `stellar serve` does after a restart.
    let resumed = dir.path().join("resumed");
    let mut killed = run(
        &grow,
        &cfg,
        &resumed,
        &["--follow", "--episodes-per-task", "3"],
    )
    .stdout(Stdio::null())
    .stderr(Stdio::null())
    .spawn()
    .unwrap();
    let latest = resumed.join("checkpoints/t_stellar_seed0/latest");
    let started = Instant::now();
    while std::fs::read_to_string(&latest).map_or(true, |l| l.trim() != "task_1") {
        assert!(
            killed.try_wait().unwrap().is_none(),
            "ended before its second task"
        );
        assert!(
            started.elapsed() < Duration::from_secs(600),
            "no checkpoint after the second task"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    killed.kill().unwrap();
    killed.wait().unwrap();
    let log = ok(
        run(
            &grow,
            &cfg,
            &resumed,
            &["--follow", "--episodes-per-task", "3", "--resume"],
        )
        .output()
        .unwrap(),
        "run --follow --resume",
    );
    assert!(log.contains("resuming from"), "{log}");
    assert!(log.contains("2 of 4 tasks done"), "{log}");

    // Two tasks, then `continue` once the dataset holds all four.
    let half = dir.path().join("half");
    export(&half, &TASKS[..2], false);
    let continued = dir.path().join("continued");
    ok(
        run(&half, &cfg, &continued, &[]).output().unwrap(),
        "2-task run",
    );
    assert_eq!(
        std::fs::read_to_string(continued.join("R_t_stellar_seed0.csv"))
            .unwrap()
            .lines()
            .count(),
        3,
        "header and 2 rows"
    );
    export(&half, &TASKS[2..], true);
    ok(
        stellar()
            .args(["continue", "--from", &s(&continued), "--dataset", &s(&half)])
            .args(["--rerun", "none"])
            .output()
            .unwrap(),
        "stellar continue",
    );

    // A dataset whose first tasks are not the run's cannot continue it.
    let other = dir.path().join("other");
    export(&other, &[TASKS[1], TASKS[0]], false);
    let refused = stellar()
        .args([
            "continue",
            "--from",
            &s(&continued),
            "--dataset",
            &s(&other),
        ])
        .args(["--rerun", "none", "--out", &s(&dir.path().join("refused"))])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains("manifest.json") && err.contains("run.tasks"),
        "the error names the manifest and the field: {err}"
    );

    let reference = learned(&batch);
    let rows: Vec<&str> = reference.r.lines().skip(1).collect();
    assert_eq!(rows.len(), 4, "{}", reference.r);
    let nonzero = rows
        .iter()
        .flat_map(|r| r.split(',').skip(1))
        .filter_map(|v| v.parse::<f64>().ok())
        .any(|v| v > 0.0);
    assert!(
        nonzero,
        "R is all zeros: the setting cannot tell runs apart\n{}",
        reference.r
    );
    assert_eq!(learned(&batch2), reference, "-w 2");
    assert_eq!(learned(&cluster), reference, "2 processes");
    assert_eq!(
        learned(&followed_cluster),
        reference,
        "2 processes, --follow"
    );
    assert_eq!(learned(&followed), reference, "run --follow");
    assert_eq!(
        learned(&resumed),
        reference,
        "run --follow, killed, --resume"
    );
    assert_eq!(learned(&continued), reference, "run + continue");
}

#[test]
fn follow_refuses_the_multitask_bound_and_a_second_run_on_the_same_folder() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let data = dir.path().join("data");
    export(&data, &TASKS[..1], false);
    let out = dir.path().join("out");
    let multitask = run_variant(&data, &cfg, &out, "multitask", &["--follow"])
        .output()
        .unwrap();
    assert!(!multitask.status.success());
    let err = String::from_utf8_lossy(&multitask.stderr);
    assert!(
        err.contains("multitask") && err.contains("--follow"),
        "{err}"
    );

    // A run holds its folder: a second one is refused with the holder's pid.
    let first = run(&data, &cfg, &out, &["--follow", "--episodes-per-task", "3"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let lock = out.join(".stellar.lock");
    let started = Instant::now();
    let holder = first.id().to_string();
    while !std::fs::read_to_string(&lock).is_ok_and(|t| t.trim() == holder) {
        assert!(started.elapsed() < Duration::from_secs(60), "no lock file");
        std::thread::sleep(Duration::from_millis(100));
    }
    let second = run(&data, &cfg, &out, &[]).output().unwrap();
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        err.contains(&format!("pid {}", first.id())),
        "the error names the holder: {err}"
    );
    // SIGTERM stops the follower cleanly: it exits on its own, with its checkpoint complete.
    let pid = first.id().to_string();
    Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    let out_first = wait(
        first,
        Duration::from_secs(300),
        "the follower after SIGTERM",
    );
    assert!(
        out_first.status.success(),
        "a stopped follower exits cleanly"
    );
}

/// A batch run on a 2-process loopback cluster over three tasks: process 1 (started, its
/// output in `dir/peer.log`) and process 0 (its stderr piped), which writes to `dir/lead`.
fn cluster_of_two(dir: &Path) -> (Child, Child) {
    let cfg = config(dir);
    let data = dir.join("data");
    export(&data, &TASKS[..3], false);
    let hosts = dir.join("hosts");
    std::fs::write(
        &hosts,
        format!("127.0.0.1:{}\n127.0.0.1:{}\n", free_port(), free_port()),
    )
    .unwrap();
    let flags = |p: &'static str| ["-n", "2", "-p", p, "--hostfile", hosts.to_str().unwrap()];
    let peer_log = std::fs::File::create(dir.join("peer.log")).unwrap();
    let peer = run(&data, &cfg, &dir.join("peer"), &flags("1"))
        .stdout(Stdio::null())
        .stderr(peer_log)
        .spawn()
        .unwrap();
    let lead = run(&data, &cfg, &dir.join("lead"), &flags("0"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    (peer, lead)
}

/// Reads process 0's stderr to its end; `on_learned` runs at each task it learned.
fn lead_log(lead: &mut Child, mut on_learned: impl FnMut()) -> String {
    use std::io::BufRead;
    let mut log = String::new();
    for line in std::io::BufReader::new(lead.stderr.take().unwrap()).lines() {
        let line = line.unwrap();
        if line.contains("learned \"") {
            on_learned();
        }
        log.push_str(&line);
        log.push('\n');
    }
    log
}

fn latest_checkpoint(out: &Path) -> String {
    std::fs::read_to_string(out.join("checkpoints/t_stellar_seed0/latest"))
        .unwrap()
        .trim()
        .to_string()
}

#[test]
fn a_cluster_that_loses_a_peer_ends_with_an_error_and_keeps_its_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let (mut peer, mut lead) = cluster_of_two(dir.path());
    // Once process 0 has learned its first task, the peer dies (SIGKILL).
    let log = lead_log(&mut lead, || {
        if peer.try_wait().unwrap().is_none() {
            peer.kill().unwrap();
            peer.wait().unwrap();
        }
    });
    let status = wait(lead, Duration::from_secs(300), "process 0").status;
    assert!(!status.success(), "{log}");
    assert!(log.contains("lost a process"), "{log}");
    assert_eq!(
        latest_checkpoint(&dir.path().join("lead")),
        "task_0",
        "the first task's checkpoint stands"
    );
}

#[test]
fn sigterm_to_a_peer_stops_the_whole_cluster_at_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let (peer, mut lead) = cluster_of_two(dir.path());
    let pid = peer.id().to_string();
    // Once process 0 has learned its first task, the peer is told to stop (SIGTERM, once).
    let mut told = false;
    let log = lead_log(&mut lead, || {
        if !told {
            Command::new("kill").args(["-TERM", &pid]).status().unwrap();
            told = true;
        }
    });
    let status = wait(lead, Duration::from_secs(300), "process 0").status;
    let peer_status = wait(peer, Duration::from_secs(60), "process 1").status;
    let peer_log = std::fs::read_to_string(dir.path().join("peer.log")).unwrap();
    assert!(
        log.contains("was told to stop: stopping the cluster"),
        "{log}"
    );
    // Both exit non-zero, saying the run did not finish, without a panic.
    assert_eq!(status.code(), Some(1), "{log}");
    assert!(log.contains("stopped by a signal"), "{log}");
    assert_eq!(peer_status.code(), Some(1), "{peer_log}");
    assert!(peer_log.contains("stopped by a signal"), "{peer_log}");
    assert!(!log.contains("panicked") && !peer_log.contains("panicked"));
    // Stopped before the third task, at a task's checkpoint.
    let latest = latest_checkpoint(&dir.path().join("lead"));
    assert!(
        ["task_0", "task_1"].contains(&latest.as_str()),
        "{latest}\n{log}"
    );
}
