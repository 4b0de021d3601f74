//! Task and episode tables: `meta/tasks.parquet` + `meta/episodes/` (v3.0), or
//! `meta/tasks.jsonl` + `meta/episodes.jsonl` (v2.x). A v3.0 task table Stellar wrote may
//! hold each task's name beside its text (`stellar/name`); other tables give tasks no name.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow::array::{Array, AsArray};
use stellar_data::Task;

use crate::columns::{column, f64_column, i64_column};
use crate::error::{Error, Result};
use crate::info::Version;
use crate::keys;
use crate::parquet_io::read_columns;

/// Where one episode's video sits (v3.0: a time window of a shared mp4 file).
#[derive(Clone, Debug, PartialEq)]
pub struct VideoRef {
    /// Chunk folder index.
    pub chunk_index: usize,
    /// File index in the chunk.
    pub file_index: usize,
    /// Episode start within the file, seconds.
    pub from_timestamp: f64,
    /// Episode end within the file, seconds.
    pub to_timestamp: f64,
}

/// One row of the episode table.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeMeta {
    /// Episode index.
    pub episode_index: usize,
    /// Task texts of the episode.
    pub tasks: Vec<String>,
    /// Index in the task table of the episode's task: the one task with its text, or, where
    /// several tasks share the text (two scenes with one instruction), its frames'
    /// `task_index`. None when no task of the table has the text.
    pub task_index: Option<usize>,
    /// Number of frames.
    pub length: usize,
    /// Chunk of the data file.
    pub data_chunk: usize,
    /// File index of the data file (v3.0; 0 for v2.x).
    pub data_file: usize,
    /// First global frame index.
    pub from_index: usize,
    /// One past the last global frame index.
    pub to_index: usize,
    /// Video location per video feature key (v3.0).
    pub videos: BTreeMap<String, VideoRef>,
    /// Stellar's success flag, when the dataset was written by Stellar.
    pub success: Option<bool>,
    /// Stellar's JSON provenance, when the dataset was written by Stellar.
    pub metadata: BTreeMap<String, serde_json::Value>,
}

/// One video feature's location columns of an episode-table batch:
/// (key, chunk_index, file_index, from_timestamp, to_timestamp).
type VideoColumns = (String, Vec<i64>, Vec<i64>, Vec<f64>, Vec<f64>);

/// Loads the task table.
pub(crate) fn load_tasks(root: &Path, version: Version) -> Result<Vec<Task>> {
    let mut tasks = match version {
        Version::V3 => load_tasks_parquet(&root.join(keys::TASKS_PARQUET))?,
        Version::V2 => load_tasks_jsonl(&root.join(keys::TASKS_JSONL))?,
    };
    tasks.sort_by_key(|t| t.index);
    Ok(tasks)
}

fn load_tasks_parquet(path: &Path) -> Result<Vec<Task>> {
    let batches = read_columns(path, &|n| {
        n == keys::TASK_INDEX
            || n == keys::TASK_PANDAS_INDEX
            || n == keys::TASK
            || n == keys::TASK_STELLAR_NAME
    })?;
    let mut out = Vec::new();
    for b in &batches {
        let idx = i64_column(
            column(b, path, keys::TASK_INDEX)?,
            path,
            keys::TASK_INDEX,
            out.len(),
        )?;
        // LeRobot writes the text as the pandas index; other writers use a `task` column.
        let (name, text) = match b.column_by_name(keys::TASK_PANDAS_INDEX) {
            Some(c) => (keys::TASK_PANDAS_INDEX, c),
            None => (keys::TASK, column(b, path, keys::TASK)?),
        };
        let text = arrow::compute::cast(text, &arrow::datatypes::DataType::Utf8)
            .map_err(|e| Error::field(path, name, format!("task text is not a string: {e}")))?;
        let text = text.as_string::<i32>();
        // Stellar's name column, where the writer kept the tasks' names.
        let names = match b.column_by_name(keys::TASK_STELLAR_NAME) {
            Some(c) => {
                use arrow::datatypes::DataType;
                if !matches!(
                    c.data_type(),
                    DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View
                ) {
                    return Err(Error::field(
                        path,
                        keys::TASK_STELLAR_NAME,
                        format!("task names must be strings, found {}", c.data_type()),
                    ));
                }
                Some(arrow::compute::cast(c, &DataType::Utf8).map_err(|e| {
                    Error::field(path, keys::TASK_STELLAR_NAME, format!("task names: {e}"))
                })?)
            }
            None => None,
        };
        let names = names.as_ref().map(|n| n.as_string::<i32>());
        for (i, &ti) in idx.iter().enumerate() {
            if text.is_null(i) || ti < 0 {
                return Err(Error::field(
                    path,
                    name,
                    format!("row {i}: null task text or negative index"),
                ));
            }
            let name = names
                .filter(|n| !n.is_null(i) && !n.value(i).trim().is_empty())
                .map(|n| n.value(i).to_string());
            out.push(Task {
                index: ti as usize,
                instruction: text.value(i).to_string(),
                name,
            });
        }
    }
    Ok(out)
}

fn read_jsonl(path: &Path) -> Result<Vec<serde_json::Value>> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        action: "reading jsonl table",
        path: path.to_path_buf(),
        source,
    })?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            serde_json::from_str(l).map_err(|source| Error::Json {
                path: path.to_path_buf(),
                source,
            })
        })
        .collect()
}

fn json_usize(path: &Path, line: usize, v: &serde_json::Value, key: &str) -> Result<usize> {
    v.get(key)
        .and_then(|x| x.as_u64())
        .map(|x| x as usize)
        .ok_or_else(|| {
            Error::field(
                path,
                key,
                format!("line {}: missing non-negative integer", line + 1),
            )
        })
}

fn load_tasks_jsonl(path: &Path) -> Result<Vec<Task>> {
    read_jsonl(path)?
        .iter()
        .enumerate()
        .map(|(i, v)| {
            Ok(Task {
                index: json_usize(path, i, v, keys::TASK_INDEX)?,
                instruction: v
                    .get(keys::TASK)
                    .and_then(|t| t.as_str())
                    .ok_or_else(|| {
                        Error::field(path, keys::TASK, format!("line {}: missing string", i + 1))
                    })?
                    .to_string(),
                name: None,
            })
        })
        .collect()
}

/// Loads the episode table, sorted by episode index. `video_keys` are the video features
/// whose location columns are read (v3.0).
pub(crate) fn load_episodes(
    root: &Path,
    version: Version,
    chunks_size: usize,
    video_keys: &[String],
) -> Result<Vec<EpisodeMeta>> {
    let mut eps = match version {
        Version::V3 => load_episodes_v3(root, video_keys)?,
        Version::V2 => load_episodes_v2(&root.join(keys::EPISODES_JSONL), chunks_size)?,
    };
    eps.sort_by_key(|e| e.episode_index);
    Ok(eps)
}

/// All `meta/episodes/chunk-*/file-*.parquet` files in order.
pub(crate) fn episode_files(root: &Path) -> Result<Vec<PathBuf>> {
    let dir = root.join(keys::EPISODES_DIR);
    let list = |d: &Path| -> Result<Vec<PathBuf>> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(d)
            .map_err(|source| Error::Io {
                action: "listing episode metadata",
                path: d.to_path_buf(),
                source,
            })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        v.sort();
        Ok(v)
    };
    let mut files = Vec::new();
    for chunk in list(&dir)?.into_iter().filter(|p| p.is_dir()) {
        files.extend(
            list(&chunk)?
                .into_iter()
                .filter(|p| p.extension().is_some_and(|e| e == "parquet")),
        );
    }
    if files.is_empty() {
        return Err(Error::format(&dir, "no episode metadata parquet files"));
    }
    Ok(files)
}

fn load_episodes_v3(root: &Path, video_keys: &[String]) -> Result<Vec<EpisodeMeta>> {
    let mut wanted: Vec<String> = [
        keys::EPISODE_INDEX,
        keys::EPISODE_TASKS,
        keys::EPISODE_LENGTH,
        keys::EP_DATA_CHUNK,
        keys::EP_DATA_FILE,
        keys::EP_FROM_INDEX,
        keys::EP_TO_INDEX,
        keys::EP_STELLAR_SUCCESS,
        keys::EP_STELLAR_METADATA,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for k in video_keys {
        wanted.extend([
            keys::ep_video_chunk(k),
            keys::ep_video_file(k),
            keys::ep_video_from(k),
            keys::ep_video_to(k),
        ]);
    }
    let mut out = Vec::new();
    for path in episode_files(root)? {
        let path = path.as_path();
        for b in read_columns(path, &|n| wanted.iter().any(|w| w == n))? {
            let int = |name: &str| i64_column(column(&b, path, name)?, path, name, 0);
            let ep = int(keys::EPISODE_INDEX)?;
            let len = int(keys::EPISODE_LENGTH)?;
            let chunk = int(keys::EP_DATA_CHUNK)?;
            let file = int(keys::EP_DATA_FILE)?;
            let from = int(keys::EP_FROM_INDEX)?;
            let to = int(keys::EP_TO_INDEX)?;
            let tasks_col = column(&b, path, keys::EPISODE_TASKS)?;
            let tasks = tasks_col.as_list_opt::<i32>().ok_or_else(|| {
                Error::field(
                    path,
                    keys::EPISODE_TASKS,
                    format!("expected list<string>, found {}", tasks_col.data_type()),
                )
            })?;
            let mut videos: Vec<VideoColumns> = Vec::new();
            for k in video_keys {
                // Datasets whose videos were never written lack these columns: no location then.
                if b.column_by_name(&keys::ep_video_chunk(k)).is_none() {
                    continue;
                }
                let from_name = keys::ep_video_from(k);
                let to_name = keys::ep_video_to(k);
                videos.push((
                    k.clone(),
                    int(&keys::ep_video_chunk(k))?,
                    int(&keys::ep_video_file(k))?,
                    f64_column(column(&b, path, &from_name)?, path, &from_name, 0)?,
                    f64_column(column(&b, path, &to_name)?, path, &to_name, 0)?,
                ));
            }
            let success = b
                .column_by_name(keys::EP_STELLAR_SUCCESS)
                .and_then(|c| c.as_boolean_opt().cloned());
            let metadata = b
                .column_by_name(keys::EP_STELLAR_METADATA)
                .and_then(|c| c.as_string_opt::<i32>().cloned());
            for i in 0..b.num_rows() {
                let nonneg = |v: i64, name: &str| -> Result<usize> {
                    usize::try_from(v).map_err(|_| {
                        Error::field(path, name, format!("row {i}: negative value {v}"))
                    })
                };
                let task_list = tasks.value(i);
                let task_list = task_list.as_string_opt::<i32>().ok_or_else(|| {
                    Error::field(path, keys::EPISODE_TASKS, "expected list<string>")
                })?;
                let md = match &metadata {
                    Some(m) if !m.is_null(i) => serde_json::from_str(m.value(i)).map_err(|e| {
                        Error::field(
                            path,
                            keys::EP_STELLAR_METADATA,
                            format!("row {i}: invalid JSON: {e}"),
                        )
                    })?,
                    _ => BTreeMap::new(),
                };
                let meta = EpisodeMeta {
                    episode_index: nonneg(ep[i], keys::EPISODE_INDEX)?,
                    tasks: (0..task_list.len())
                        .map(|j| task_list.value(j).to_string())
                        .collect(),
                    task_index: None,
                    length: nonneg(len[i], keys::EPISODE_LENGTH)?,
                    data_chunk: nonneg(chunk[i], keys::EP_DATA_CHUNK)?,
                    data_file: nonneg(file[i], keys::EP_DATA_FILE)?,
                    from_index: nonneg(from[i], keys::EP_FROM_INDEX)?,
                    to_index: nonneg(to[i], keys::EP_TO_INDEX)?,
                    videos: videos
                        .iter()
                        .map(|(k, c, f, s, e)| {
                            (
                                k.clone(),
                                VideoRef {
                                    chunk_index: c[i].max(0) as usize,
                                    file_index: f[i].max(0) as usize,
                                    from_timestamp: s[i],
                                    to_timestamp: e[i],
                                },
                            )
                        })
                        .collect(),
                    success: success
                        .as_ref()
                        .filter(|s| !s.is_null(i))
                        .map(|s| s.value(i)),
                    metadata: md,
                };
                if meta.to_index < meta.from_index || meta.to_index - meta.from_index != meta.length
                {
                    return Err(Error::field(
                        path,
                        keys::EPISODE_LENGTH,
                        format!(
                            "episode {}: length {} disagrees with dataset_from_index {} .. dataset_to_index {}",
                            meta.episode_index, meta.length, meta.from_index, meta.to_index
                        ),
                    ));
                }
                out.push(meta);
            }
        }
    }
    Ok(out)
}

fn load_episodes_v2(path: &Path, chunks_size: usize) -> Result<Vec<EpisodeMeta>> {
    let mut rows: Vec<(usize, Vec<String>, usize)> = read_jsonl(path)?
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let tasks = v
                .get(keys::EPISODE_TASKS)
                .and_then(|t| t.as_array())
                .map(|a| {
                    a.iter()
                        .filter_map(|s| s.as_str().map(String::from))
                        .collect()
                })
                .unwrap_or_default();
            Ok((
                json_usize(path, i, v, keys::EPISODE_INDEX)?,
                tasks,
                json_usize(path, i, v, keys::EPISODE_LENGTH)?,
            ))
        })
        .collect::<Result<_>>()?;
    rows.sort_by_key(|r| r.0);
    // v2.x has no global offsets in its tables: they are the running sum of lengths.
    let mut from = 0;
    Ok(rows
        .into_iter()
        .map(|(ep, tasks, length)| {
            let m = EpisodeMeta {
                episode_index: ep,
                tasks,
                task_index: None,
                length,
                data_chunk: ep / chunks_size.max(1),
                data_file: 0,
                from_index: from,
                to_index: from + length,
                videos: BTreeMap::new(),
                success: None,
                metadata: BTreeMap::new(),
            };
            from += length;
            m
        })
        .collect())
}
