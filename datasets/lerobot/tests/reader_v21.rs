//! The v2.1 layout (one parquet file per episode, jsonl tables): the real v3.0 sample is
//! rewritten as v2.1 here, and both layouts must read to the same episodes.

mod common;
use common::{open_tabular, sample};

use std::fs::File;
use std::path::Path;

use anyhow::Result;
use arrow::array::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde_json::json;
use stellar_data::Episode;
use stellar_lerobot::Version;

fn to_v21(dst: &Path) -> Result<()> {
    let v3 = open_tabular(sample())?;
    let src = sample().join("data/chunk-000/file-000.parquet");
    let batches: Vec<RecordBatch> = ParquetRecordBatchReaderBuilder::try_new(File::open(&src)?)?
        .build()?
        .collect::<Result<_, _>>()?;
    let schema = batches[0].schema();
    let all = arrow::compute::concat_batches(&schema, &batches)?;
    std::fs::create_dir_all(dst.join("data/chunk-000"))?;
    std::fs::create_dir_all(dst.join("meta"))?;
    let mut episodes = String::new();
    for e in v3.episodes() {
        let part = all.slice(e.from_index, e.length);
        let f = File::create(dst.join(format!(
            "data/chunk-000/episode_{:06}.parquet",
            e.episode_index
        )))?;
        let mut w = ArrowWriter::try_new(f, schema.clone(), None)?;
        w.write(&part)?;
        w.close()?;
        episodes.push_str(&format!(
            "{}\n",
            json!({"episode_index": e.episode_index, "tasks": e.tasks, "length": e.length})
        ));
    }
    std::fs::write(dst.join("meta/episodes.jsonl"), episodes)?;
    let tasks: String = v3
        .spec()
        .tasks
        .iter()
        .map(|t| {
            format!(
                "{}\n",
                json!({"task_index": t.index, "task": t.instruction})
            )
        })
        .collect();
    std::fs::write(dst.join("meta/tasks.jsonl"), tasks)?;
    let mut info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sample().join("meta/info.json"))?)?;
    info["codebase_version"] = json!("v2.1");
    info["total_chunks"] = json!(1);
    info["data_path"] = json!("data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet");
    info["video_path"] =
        json!("videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4");
    std::fs::write(dst.join("meta/info.json"), info.to_string())?;
    Ok(())
}

#[test]
fn v21_layout_reads_the_same_episodes_as_v30() -> Result<()> {
    let dir = tempfile::tempdir()?;
    to_v21(dir.path())?;
    let v21 = open_tabular(dir.path())?;
    assert_eq!(v21.version(), Version::V2);
    assert_eq!(v21.spec().num_episodes, 4);
    assert_eq!(v21.spec().num_frames, 1492);
    // Two video keys x four episodes, one missing file each.
    assert_eq!(v21.video_status().iter().filter(|v| !v.exists).count(), 8);
    assert!(
        v21.warnings()
            .iter()
            .any(|w| w.contains("4 of 4 declared video files missing")),
        "{:?}",
        v21.warnings()
    );
    let a: Vec<Episode> = v21.stream().collect::<stellar_data::Result<_>>()?;
    let b: Vec<Episode> = open_tabular(sample())?
        .stream()
        .collect::<stellar_data::Result<_>>()?;
    assert_eq!(a.len(), 4);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.index, y.index);
        assert_eq!(x.task, y.task);
        assert_eq!(x.frames, y.frames);
    }
    Ok(())
}

#[test]
fn v21_missing_episode_file_names_the_file() -> Result<()> {
    let dir = tempfile::tempdir()?;
    to_v21(dir.path())?;
    std::fs::remove_file(dir.path().join("data/chunk-000/episode_000002.parquet"))?;
    let ds = open_tabular(dir.path())?;
    assert!(ds.read_episode(1).is_ok());
    let err = ds
        .read_episode(2)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("episode_000002.parquet"), "{err}");
    Ok(())
}
