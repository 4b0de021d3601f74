//! Opening an existing v3.0 dataset for appending: what is committed (tasks, counts, the next
//! free file indices, the aggregated statistics), after checking that the dataset holds
//! exactly the features the writer's configuration would write. Every refusal names the file
//! and the field.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow::datatypes::Schema;
use serde_json::Value;

use crate::commit::data_file_index;
use crate::error::{Error, Result};
use crate::info::{Info, Version};
use crate::keys;
use crate::meta::{episode_files, load_episodes, load_tasks};
use crate::meta_write::{data_schema, empty_stats, episodes_batch, io};
use crate::parquet_io::open_builder;
use crate::stats::RunningStats;
use crate::writer::WriterConfig;

/// The committed state an appending writer continues from.
pub(crate) struct Existing {
    /// `meta/info.json` as written (unknown keys are kept).
    pub(crate) info: Value,
    /// Task texts in task-index order.
    pub(crate) tasks: Vec<String>,
    /// Task names beside `tasks` (None for a task without one).
    pub(crate) task_names: Vec<Option<String>>,
    /// Committed episodes.
    pub(crate) episodes: usize,
    /// Committed frames.
    pub(crate) frames: usize,
    /// Aggregated statistics of the committed frames.
    pub(crate) stats: BTreeMap<String, RunningStats>,
    /// Last (chunk, file) of a data file the episode table names.
    pub(crate) last_data: Option<(usize, usize)>,
    /// Last (chunk, file) of an episode-metadata file.
    pub(crate) last_episodes_file: Option<(usize, usize)>,
    /// Files per chunk folder, as the dataset declares.
    pub(crate) chunks_size: usize,
}

/// Reads and checks the committed dataset at `root` against `cfg`.
pub(crate) fn open_existing(root: &Path, cfg: &WriterConfig) -> Result<Existing> {
    let info_path = root.join(keys::INFO_PATH);
    let text =
        std::fs::read_to_string(&info_path).map_err(io("reading dataset info", &info_path))?;
    let raw: Value = serde_json::from_str(&text).map_err(|source| Error::Json {
        path: info_path.clone(),
        source,
    })?;
    let info: Info = serde_json::from_value(raw.clone()).map_err(|source| Error::Json {
        path: info_path.clone(),
        source,
    })?;
    if info.version(root)? != Version::V3 {
        return Err(Error::field(
            &info_path,
            "codebase_version",
            format!(
                "{:?}: only v3.0 datasets can be appended to",
                info.codebase_version
            ),
        ));
    }
    check_info(&info_path, &info, cfg)?;
    if info.chunks_size == 0 {
        return Err(Error::field(&info_path, "chunks_size", "must be positive"));
    }
    let tasks = load_tasks(root, Version::V3)?;
    for (i, t) in tasks.iter().enumerate() {
        if t.index != i {
            return Err(Error::field(
                root.join(keys::TASKS_PARQUET),
                keys::TASK_INDEX,
                format!("task indices are not 0..{}: found {}", tasks.len(), t.index),
            ));
        }
    }
    let episodes = load_episodes(root, Version::V3, info.chunks_size, &[])?;
    let mut frames = 0;
    for (i, e) in episodes.iter().enumerate() {
        if e.episode_index != i || e.from_index != frames {
            return Err(Error::field(
                root.join(keys::EPISODES_DIR),
                keys::EPISODE_INDEX,
                format!(
                    "episode table row {i} is episode {} from frame {}; appending needs episodes 0.. in order, each starting where the last ended ({frames})",
                    e.episode_index, e.from_index
                ),
            ));
        }
        frames += e.length;
    }
    for (field, declared, actual) in [
        ("total_episodes", info.total_episodes, episodes.len()),
        ("total_frames", info.total_frames, frames),
        ("total_tasks", info.total_tasks, tasks.len()),
    ] {
        if declared != actual {
            return Err(Error::field(
                &info_path,
                field,
                format!("declares {declared}, the dataset's tables hold {actual}"),
            ));
        }
    }
    let last_data = episodes.iter().map(|e| (e.data_chunk, e.data_file)).max();
    let files = episode_files(root)?;
    let last_episodes_file = files
        .iter()
        .filter_map(|p| data_file_index(p))
        .filter(|(_, _, tmp)| !tmp)
        .map(|(chunk, file, _)| (chunk, file))
        .max();
    if let Some(first) = files.first() {
        check_episodes_schema(first, cfg)?;
    }
    if let Some((c, f)) = last_data {
        let rel = keys::DATA_PATH_V30
            .replace("{chunk_index:03d}", &format!("{c:03}"))
            .replace("{file_index:03d}", &format!("{f:03}"));
        check_data_schema(&root.join(rel), cfg)?;
    }
    let stats = load_stats(root, cfg)?;
    Ok(Existing {
        info: raw,
        task_names: tasks.iter().map(|t| t.name.clone()).collect(),
        tasks: tasks.into_iter().map(|t| t.instruction).collect(),
        episodes: episodes.len(),
        frames,
        stats,
        last_data,
        last_episodes_file,
        chunks_size: info.chunks_size,
    })
}

/// Compares the declared features, rate and layout with what `cfg` writes.
fn check_info(path: &Path, info: &Info, cfg: &WriterConfig) -> Result<()> {
    if info.data_path != keys::DATA_PATH_V30 {
        return Err(Error::field(
            path,
            "data_path",
            format!(
                "{:?}; this writer writes {:?}",
                info.data_path,
                keys::DATA_PATH_V30
            ),
        ));
    }
    if info.fps != f64::from(cfg.fps) {
        return Err(Error::field(
            path,
            "fps",
            format!(
                "the dataset has {}, the appended episodes {}",
                info.fps, cfg.fps
            ),
        ));
    }
    if let Some(rt) = &cfg.robot_type
        && info.robot_type.as_ref() != Some(rt)
    {
        return Err(Error::field(
            path,
            "robot_type",
            format!(
                "the dataset has {:?}, the appended episodes {rt:?}",
                info.robot_type
            ),
        ));
    }
    let want = crate::meta_write::info_json(cfg);
    let want = want
        .get("features")
        .and_then(Value::as_object)
        .cloned()
        .unwrap_or_default();
    for (key, have) in &info.features {
        let field = format!("features.{key}");
        if have.get("dtype").and_then(Value::as_str) == Some("video") {
            return Err(Error::field(
                path,
                field,
                "a video feature: appending to datasets with video cameras is not supported yet (new datasets can store cameras as video)",
            ));
        }
        let Some(w) = want.get(key) else {
            return Err(Error::field(
                path,
                field,
                "the dataset has this feature, the appended episodes do not",
            ));
        };
        for part in ["dtype", "shape", "names"] {
            // LeRobot's image names and the scalar columns' null names carry no meaning for
            // appending; state and action names must agree.
            if part == "names" && key != keys::STATE && key != keys::ACTION {
                continue;
            }
            let (h, w) = (have.get(part), w.get(part));
            if h != w {
                return Err(Error::field(
                    path,
                    format!("{field}.{part}"),
                    format!(
                        "the dataset has {}, the appended episodes {}",
                        h.map_or("nothing".into(), Value::to_string),
                        w.map_or("nothing".into(), Value::to_string)
                    ),
                ));
            }
        }
    }
    for key in want.keys() {
        if !info.features.contains_key(key) {
            return Err(Error::field(
                path,
                format!("features.{key}"),
                "the appended episodes have this feature, the dataset does not",
            ));
        }
    }
    Ok(())
}

/// Checks that the fields of the parquet file at `path` are `want`'s, naming the first that
/// differs.
fn check_schema(path: &Path, want: &Schema) -> Result<()> {
    let builder = open_builder(path)?;
    let have = builder.schema();
    for w in want.fields() {
        match have.field_with_name(w.name()) {
            Ok(h) if h.data_type() == w.data_type() => {}
            Ok(h) => {
                return Err(Error::field(
                    path,
                    w.name(),
                    format!(
                        "column type {}, the appending writer writes {}",
                        h.data_type(),
                        w.data_type()
                    ),
                ));
            }
            Err(_) => {
                return Err(Error::field(
                    path,
                    w.name(),
                    "column missing; the appending writer writes it",
                ));
            }
        }
    }
    if let Some(extra) = have
        .fields()
        .iter()
        .find(|h| want.field_with_name(h.name()).is_err())
    {
        return Err(Error::field(
            path,
            extra.name(),
            "column the appending writer does not write",
        ));
    }
    Ok(())
}

fn check_data_schema(path: &Path, cfg: &WriterConfig) -> Result<()> {
    check_schema(path, &data_schema(cfg))
}

/// LeRobot's loader concatenates every episode-metadata file, so they must share a schema.
fn check_episodes_schema(path: &Path, cfg: &WriterConfig) -> Result<()> {
    let want = episodes_batch(path, cfg, &[], 0, 0)?;
    check_schema(path, &want.schema())
}

/// The aggregated statistics of `stats.json`, one accumulator per feature of `cfg`.
fn load_stats(root: &Path, cfg: &WriterConfig) -> Result<BTreeMap<String, RunningStats>> {
    let path: PathBuf = root.join(keys::STATS_PATH);
    let text = std::fs::read_to_string(&path).map_err(io("reading statistics", &path))?;
    let v: Value = serde_json::from_str(&text).map_err(|source| Error::Json {
        path: path.clone(),
        source,
    })?;
    let mut out = empty_stats(cfg);
    for (key, s) in out.iter_mut() {
        let entry = v
            .get(key)
            .ok_or_else(|| Error::field(&path, key, "no statistics for this feature"))?;
        let image = key.starts_with(keys::IMAGES_PREFIX);
        let dim = s.summary()[0].len();
        *s = RunningStats::from_json(&path, key, entry, dim, image)?;
    }
    Ok(out)
}
