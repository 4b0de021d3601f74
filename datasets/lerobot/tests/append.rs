//! Appending to a dataset: the result equals writing everything at once (frames, task
//! indices, statistics), mismatched features are refused naming file and field, commits are
//! all-or-nothing, and a process killed at any crash point of an append leaves the dataset as
//! it was (or, past the commit point, as appended), with the next append working.

mod common;

use std::path::Path;
use std::process::Command;

use anyhow::{Context, Result};
use common::*;
use stellar_data::{CRASH_ENV, Episode};
use stellar_lerobot::{LeRobotDataset, LeRobotWriter, WriterConfig};

fn write_new(root: &Path, eps: &[Episode]) -> Result<()> {
    let mut w = LeRobotWriter::create(root, config())?;
    for e in eps {
        w.add_episode(e)?;
    }
    w.finish()?;
    Ok(())
}

fn append(root: &Path, eps: &[Episode]) -> Result<stellar_lerobot::WriteSummary> {
    let mut w = LeRobotWriter::append(root, config())?;
    for e in eps {
        w.add_episode(e)?;
    }
    Ok(w.finish()?)
}

/// Asserts the dataset at `root` is the one-shot dataset at `reference`: the same episodes
/// frame by frame, task table, episode table (data file locations aside), counts and
/// statistics (to float tolerance).
fn assert_same_dataset(root: &Path, reference: &Path) -> Result<()> {
    let (a, b) = (
        LeRobotDataset::open(root)?,
        LeRobotDataset::open(reference)?,
    );
    assert_eq!(a.spec().tasks, b.spec().tasks, "task tables");
    assert_eq!(a.spec().num_frames, b.spec().num_frames);
    let strip = |ds: &LeRobotDataset| -> Vec<_> {
        ds.episodes()
            .iter()
            .map(|e| {
                let mut e = e.clone();
                (e.data_chunk, e.data_file) = (0, 0);
                e
            })
            .collect()
    };
    assert_eq!(strip(&a), strip(&b), "episode tables");
    let (ea, eb) = (read_all(root)?, read_all(reference)?);
    assert_episodes(&ea, &eb);
    for (x, y) in ea.iter().zip(&eb) {
        assert_eq!(
            x.task.index, y.task.index,
            "task index of episode {}",
            x.index
        );
    }
    assert_json_close(
        &read_json(&root.join("meta/stats.json"))?,
        &read_json(&reference.join("meta/stats.json"))?,
        "stats",
    );
    let (ia, ib) = (
        read_json(&root.join("meta/info.json"))?,
        read_json(&reference.join("meta/info.json"))?,
    );
    for k in [
        "total_episodes",
        "total_frames",
        "total_tasks",
        "splits",
        "features",
        "fps",
    ] {
        assert_eq!(ia[k], ib[k], "info.json {k}");
    }
    Ok(())
}

#[test]
fn append_equals_writing_everything_at_once() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (one_shot, appended) = (dir.path().join("one-shot"), dir.path().join("appended"));
    let (first, second) = (first_batch()?, second_batch()?);
    let all: Vec<Episode> = first.iter().chain(&second).cloned().collect();
    write_new(&one_shot, &all)?;
    write_new(&appended, &first)?;
    let s = append(&appended, &second)?;
    assert_eq!(
        (s.episodes, s.frames, s.tasks),
        (6, all.iter().map(Episode::len).sum(), 3)
    );
    assert_eq!(
        (s.added_episodes, s.added_frames, s.added_tasks),
        (3, 13, 1)
    );
    assert_episodes(&read_all(&appended)?, &all);
    assert_same_dataset(&appended, &one_shot)?;
    let ds = LeRobotDataset::open(&appended)?;
    let tasks: Vec<(usize, &str)> = ds
        .spec()
        .tasks
        .iter()
        .map(|t| (t.index, t.instruction.as_str()))
        .collect();
    assert_eq!(tasks, [(0, PUSH), (1, HAMMER), (2, FAUCET)]);
    // The append wrote its own data file and episode-metadata file; the first ones are intact.
    assert!(appended.join("data/chunk-000/file-001.parquet").is_file());
    assert!(
        appended
            .join("meta/episodes/chunk-000/file-001.parquet")
            .is_file()
    );
    assert_eq!(ds.episodes()[3].data_file, 1);
    assert_eq!(ds.episodes()[2].data_file, 0);
    Ok(())
}

#[test]
fn per_episode_commits_publish_one_episode_at_a_time() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (one_shot, root) = (dir.path().join("one-shot"), dir.path().join("ingest"));
    let (first, second) = (first_batch()?, second_batch()?);
    let all: Vec<Episode> = first.iter().chain(&second).cloned().collect();
    write_new(&one_shot, &all)?;
    write_new(&root, &first)?;
    let mut w = LeRobotWriter::append(&root, config())?;
    for (i, e) in second.iter().enumerate() {
        assert_eq!(w.add_episode(e)?, 3 + i);
        // Not yet visible.
        assert_eq!(LeRobotDataset::open(&root)?.spec().num_episodes, 3 + i);
        let s = w.commit()?;
        assert_eq!(s.episodes, 4 + i);
        let back = read_all(&root)?;
        assert_episodes(&back, &all[..4 + i]);
    }
    // A commit with nothing pending changes nothing.
    let before = tree(&root)?;
    w.commit()?;
    assert_eq!(tree(&root)?, before);
    drop(w);
    assert_same_dataset(&root, &one_shot)?;
    // One episode-metadata file per commit, LeRobot's layout.
    assert!(
        root.join("meta/episodes/chunk-000/file-003.parquet")
            .is_file()
    );
    Ok(())
}

#[test]
fn an_empty_dataset_takes_appends() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (reference, root) = (dir.path().join("reference"), dir.path().join("empty"));
    write_new(&reference, &first_batch()?)?;
    write_new(&root, &[])?;
    assert_eq!(LeRobotDataset::open(&root)?.spec().num_episodes, 0);
    append(&root, &first_batch()?)?;
    assert_same_dataset(&root, &reference)
}

/// Appends with `cfg` and returns the error text (empty if it was accepted).
fn refusal(root: &Path, cfg: WriterConfig) -> String {
    LeRobotWriter::append(root, cfg)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default()
}

#[test]
fn mismatched_features_are_refused_naming_file_and_field() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("ds");
    let first = first_batch()?;
    write_new(&root, &first)?;
    let before = tree(&root)?;
    let info = "meta/info.json";

    let mut c = config();
    c.fps = 20;
    let e = refusal(&root, c);
    assert!(
        e.contains(info) && e.contains("`fps`") && e.contains("20"),
        "{e}"
    );

    let mut c = config();
    c.state_names[2] = "elbow".into();
    let e = refusal(&root, c);
    assert!(
        e.contains(info) && e.contains("features.observation.state.names") && e.contains("elbow"),
        "{e}"
    );

    let mut c = config();
    c.action_names.push("a3".into());
    let e = refusal(&root, c);
    assert!(e.contains("features.action.shape"), "{e}");

    let mut c = config();
    c.cameras[0].height = 16;
    let e = refusal(&root, c);
    assert!(e.contains("features.observation.images.front.shape"), "{e}");

    let mut c = config();
    c.cameras.clear();
    let e = refusal(&root, c);
    assert!(
        e.contains("features.observation.images.front")
            && e.contains("the appended episodes do not"),
        "{e}"
    );

    let mut c = config();
    let mut extra = c.cameras[0].clone();
    extra.name = "wrist".into();
    c.cameras.push(extra);
    let e = refusal(&root, c);
    assert!(e.contains("features.observation.images.wrist"), "{e}");

    let mut c = config();
    c.robot_type = Some("other-arm".into());
    let e = refusal(&root, c);
    assert!(e.contains(info) && e.contains("robot_type"), "{e}");

    // A corrupted count is caught before anything is written.
    let info_path = root.join(info);
    let good = std::fs::read_to_string(&info_path)?;
    std::fs::write(
        &info_path,
        good.replace("\"total_frames\": 16", "\"total_frames\": 17"),
    )?;
    let e = refusal(&root, config());
    assert!(e.contains(info) && e.contains("total_frames"), "{e}");
    std::fs::write(&info_path, good)?;

    let e = refusal(&dir.path().join("missing"), config());
    assert!(e.contains("no dataset folder"), "{e}");

    // Nothing was touched by the refusals, and the right config still appends.
    assert_eq!(tree(&root)?, before);
    assert_episodes(&read_all(&root)?, &first);
    append(&root, &second_batch()?)?;
    assert_eq!(read_all(&root)?.len(), 6);
    Ok(())
}

#[test]
fn episodes_that_do_not_fit_are_refused_and_the_dataset_keeps_the_rest() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("ds");
    write_new(&root, &first_batch()?)?;
    let mut w = LeRobotWriter::append(&root, config())?;
    w.add_episode(&second_batch()?[0])?;
    let mut bad = episode(9, FAUCET, 3)?;
    bad.frames[1].state.pop();
    let e = w
        .add_episode(&bad)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("episode 9 frame 1 state"), "{e}");
    assert_eq!(w.finish()?.episodes, 4);
    assert_eq!(read_all(&root)?.len(), 4);
    Ok(())
}

#[test]
fn a_second_writer_on_the_same_dataset_is_refused() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("ds");
    write_new(&root, &first_batch()?)?;
    let w = LeRobotWriter::append(&root, config())?;
    let e = refusal(&root, config());
    assert!(e.contains("another writer"), "{e}");
    drop(w);
    assert!(refusal(&root, config()).is_empty());
    Ok(())
}

#[test]
fn staged_metadata_files_are_published_with_the_commit() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("ds");
    write_new(&root, &first_batch()?)?;
    let mut w = LeRobotWriter::append(&root, config())?;
    w.add_episode(&second_batch()?[0])?;
    w.stage_meta_file("report.json", b"{\"n\": 4}".to_vec())?;
    assert!(w.stage_meta_file("info.json", vec![]).is_err());
    assert!(w.stage_meta_file("../escape.json", vec![]).is_err());
    assert!(!root.join("meta/report.json").exists());
    w.finish()?;
    assert_eq!(
        std::fs::read_to_string(root.join("meta/report.json"))?,
        "{\"n\": 4}"
    );
    Ok(())
}

/// Environment variable handing the child half of the kill test its dataset.
const CHILD_ROOT: &str = "STELLAR_TEST_APPEND_CHILD_ROOT";

/// The child process of [`killed_appends_leave_the_dataset_as_before`]: appends the second
/// batch to `$STELLAR_TEST_APPEND_CHILD_ROOT` (with `STELLAR_CRASH_AT` set by the parent, it
/// aborts on the way). Run directly, without the variable, it has nothing to do.
#[test]
fn kill_test_child_appends_when_asked() -> Result<()> {
    let Some(root) = std::env::var_os(CHILD_ROOT) else {
        return Ok(());
    };
    append(Path::new(&root), &second_batch()?)?;
    Ok(())
}

/// Runs the child appender on `root`, aborting at `point`; returns whether it was aborted.
fn run_killed_append(root: &Path, point: &str) -> Result<bool> {
    let out = Command::new(std::env::current_exe()?)
        .args([
            "--exact",
            "kill_test_child_appends_when_asked",
            "--nocapture",
        ])
        .env(CHILD_ROOT, root)
        .env(CRASH_ENV, point)
        .output()
        .context("running the child appender")?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    let aborted = !out.status.success()
        && stderr.contains(&format!(
            "crash point `{}`",
            point.split('@').next().unwrap_or(point)
        ));
    if !aborted {
        eprintln!("child at {point}: {:?}\n{stderr}", out.status);
    }
    Ok(aborted)
}

#[test]
fn killed_appends_leave_the_dataset_as_before() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (first, second) = (first_batch()?, second_batch()?);
    let all: Vec<Episode> = first.iter().chain(&second).cloned().collect();
    let one_shot = dir.path().join("one-shot");
    write_new(&one_shot, &all)?;
    for (point, committed) in [
        ("lerobot-after-episode@2", false),
        ("lerobot-before-commit", false),
        ("lerobot-after-commit", true),
    ] {
        let root = dir.path().join(point.replace('@', "-"));
        write_new(&root, &first)?;
        let stats_before = read_json(&root.join("meta/stats.json"))?;
        assert!(
            run_killed_append(&root, point)?,
            "the child was not aborted at {point}"
        );
        let leftovers: Vec<_> = tree(&root)?
            .into_iter()
            .filter(|p| p.to_string_lossy().contains("stellar-"))
            .collect();
        assert!(
            !leftovers.is_empty(),
            "{point}: the kill left nothing to clean up"
        );
        if committed {
            assert_same_dataset(&root, &one_shot)?;
        } else {
            // Exactly the dataset before the append.
            assert_episodes(&read_all(&root)?, &first);
            assert_eq!(LeRobotDataset::open(&root)?.spec().tasks.len(), 2);
            assert_eq!(read_json(&root.join("meta/stats.json"))?, stats_before);
            // The next append cleans up and completes the dataset.
            append(&root, &second)?;
            assert_same_dataset(&root, &one_shot)?;
        }
        // Nothing of the interrupted append is left once a writer has opened the dataset again.
        drop(LeRobotWriter::append(&root, config())?);
        let left: Vec<_> = tree(&root)?
            .into_iter()
            .filter(|p| p.to_string_lossy().contains("stellar-"))
            .collect();
        assert!(left.is_empty(), "{point}: {left:?}");
        assert_same_dataset(&root, &one_shot)?;
    }
    Ok(())
}
