//! The v3.0 files the writer produces besides the frames: the data schema, `info.json`,
//! `tasks.parquet`, an episode-metadata file and `stats.json`. Every file is synced to disk
//! before its writer returns, so a commit that follows can rely on it.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BooleanArray, Float64Array, Int64Array, ListArray, RecordBatch, StringArray,
};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field, Fields, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use serde_json::{Value, json};

use crate::error::{Error, Result};
use crate::keys;
use crate::meta::VideoRef;
use crate::stats::RunningStats;
use crate::writer::WriterConfig;

/// One episode-table row, kept until the commit that publishes it.
pub(crate) struct EpisodeRow {
    pub(crate) index: usize,
    pub(crate) task: String,
    pub(crate) length: usize,
    pub(crate) chunk: usize,
    pub(crate) file: usize,
    pub(crate) from: usize,
    pub(crate) success: Option<bool>,
    pub(crate) metadata: String,
    pub(crate) stats: BTreeMap<String, RunningStats>,
    /// Where each camera's frames sit when cameras are videos, in `cfg.cameras` order.
    pub(crate) videos: Vec<VideoRef>,
}

/// Maps an I/O error to one naming `path`.
pub(crate) fn io<'a>(
    action: &'static str,
    path: &'a Path,
) -> impl FnOnce(std::io::Error) -> Error + 'a {
    move |source| Error::Io {
        action,
        path: path.to_path_buf(),
        source,
    }
}

pub(crate) fn element(dt: DataType) -> Arc<Field> {
    Arc::new(Field::new("element", dt, true))
}

pub(crate) fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new(keys::IMAGE_BYTES, DataType::Binary, true),
        Field::new(keys::IMAGE_PATH, DataType::Utf8, true),
    ])
}

/// The numeric features and their widths, in `info.json` order.
pub(crate) fn numeric_features(cfg: &WriterConfig) -> Vec<(String, usize)> {
    vec![
        (keys::STATE.into(), cfg.state_names.len()),
        (keys::ACTION.into(), cfg.action_names.len()),
        (keys::TIMESTAMP.into(), 1),
        (keys::FRAME_INDEX.into(), 1),
        (keys::EPISODE_INDEX.into(), 1),
        (keys::INDEX.into(), 1),
        (keys::TASK_INDEX.into(), 1),
    ]
}

/// Empty statistics accumulators for every feature of `cfg` (numeric and cameras).
pub(crate) fn empty_stats(cfg: &WriterConfig) -> BTreeMap<String, RunningStats> {
    let mut stats = BTreeMap::new();
    for (k, dim) in numeric_features(cfg) {
        stats.insert(k, RunningStats::new(dim));
    }
    for c in &cfg.cameras {
        stats.insert(keys::image_key(&c.name), RunningStats::new_image(3));
    }
    stats
}

/// Hugging Face `datasets` feature types of the data columns.
fn hf_features(cfg: &WriterConfig) -> Value {
    let list = |n: usize| json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": n, "_type": "List"});
    let mut m = serde_json::Map::new();
    m.insert(keys::STATE.into(), list(cfg.state_names.len()));
    m.insert(keys::ACTION.into(), list(cfg.action_names.len()));
    // Video cameras live in the mp4 files, not in the data files.
    for c in cfg.cameras.iter().filter(|_| cfg.video.is_none()) {
        m.insert(keys::image_key(&c.name), json!({"_type": "Image"}));
    }
    m.insert(
        keys::TIMESTAMP.into(),
        json!({"dtype": "float32", "_type": "Value"}),
    );
    for k in [
        keys::FRAME_INDEX,
        keys::EPISODE_INDEX,
        keys::INDEX,
        keys::TASK_INDEX,
    ] {
        m.insert(k.into(), json!({"dtype": "int64", "_type": "Value"}));
    }
    Value::Object(m)
}

/// Arrow schema of the data files.
pub(crate) fn data_schema(cfg: &WriterConfig) -> SchemaRef {
    let mut fields = vec![
        Field::new(
            keys::STATE,
            DataType::FixedSizeList(element(DataType::Float32), cfg.state_names.len() as i32),
            true,
        ),
        Field::new(
            keys::ACTION,
            DataType::FixedSizeList(element(DataType::Float32), cfg.action_names.len() as i32),
            true,
        ),
    ];
    for c in cfg.cameras.iter().filter(|_| cfg.video.is_none()) {
        fields.push(Field::new(
            keys::image_key(&c.name),
            DataType::Struct(image_fields()),
            true,
        ));
    }
    fields.extend([
        Field::new(keys::TIMESTAMP, DataType::Float32, true),
        Field::new(keys::FRAME_INDEX, DataType::Int64, true),
        Field::new(keys::EPISODE_INDEX, DataType::Int64, true),
        Field::new(keys::INDEX, DataType::Int64, true),
        Field::new(keys::TASK_INDEX, DataType::Int64, true),
    ]);
    // Hugging Face `datasets` reads its feature types from this metadata entry.
    let hf = json!({ "info": { "features": hf_features(cfg) } }).to_string();
    Arc::new(Schema::new_with_metadata(
        fields,
        [("huggingface".to_string(), hf)].into_iter().collect(),
    ))
}

/// `info.json` of a new dataset with no episodes yet; [`set_totals`] fills the counts.
pub(crate) fn info_json(cfg: &WriterConfig) -> Value {
    let mut features = serde_json::Map::new();
    let vec_feature =
        |names: &[String]| json!({"dtype": "float32", "shape": [names.len()], "names": names});
    features.insert(keys::STATE.into(), vec_feature(&cfg.state_names));
    features.insert(keys::ACTION.into(), vec_feature(&cfg.action_names));
    for c in &cfg.cameras {
        let names = ["height", "width", "channels"];
        let feature = match &cfg.video {
            None => json!({"dtype": "image", "shape": [c.height, c.width, 3], "names": names}),
            // What LeRobot's `get_video_info` records for a file it encoded.
            Some(v) => json!({
                "dtype": "video",
                "shape": [c.height, c.width, 3],
                "names": names,
                "info": {
                    "video.height": c.height,
                    "video.width": c.width,
                    "video.codec": v.codec.name(),
                    "video.pix_fmt": "yuv420p",
                    "video.is_depth_map": false,
                    "video.fps": cfg.fps,
                    "video.channels": 3,
                    "has_audio": false,
                },
            }),
        };
        features.insert(keys::image_key(&c.name), feature);
    }
    features.insert(
        keys::TIMESTAMP.into(),
        json!({"dtype": "float32", "shape": [1], "names": null}),
    );
    for k in [
        keys::FRAME_INDEX,
        keys::EPISODE_INDEX,
        keys::INDEX,
        keys::TASK_INDEX,
    ] {
        features.insert(
            k.into(),
            json!({"dtype": "int64", "shape": [1], "names": null}),
        );
    }
    json!({
        "codebase_version": keys::V30,
        "robot_type": cfg.robot_type,
        "total_episodes": 0,
        "total_frames": 0,
        "total_tasks": 0,
        "chunks_size": cfg.chunks_size,
        "data_files_size_in_mb": cfg.data_file_size_mb,
        "video_files_size_in_mb": 500,
        "fps": cfg.fps,
        "splits": {"train": "0:0"},
        "data_path": keys::DATA_PATH_V30,
        "video_path": cfg.video.as_ref().map(|_| keys::VIDEO_PATH_V30),
        "features": features,
    })
}

/// Sets the counts and the train split of an `info.json` value (other keys stay as they are).
pub(crate) fn set_totals(info: &mut Value, episodes: usize, frames: usize, tasks: usize) {
    if let Value::Object(m) = info {
        m.insert("total_episodes".into(), json!(episodes));
        m.insert("total_frames".into(), json!(frames));
        m.insert("total_tasks".into(), json!(tasks));
        m.insert("splits".into(), json!({"train": format!("0:{episodes}")}));
    }
}

/// `stats.json` of the aggregated statistics.
pub(crate) fn stats_json(stats: &BTreeMap<String, RunningStats>) -> Value {
    Value::Object(
        stats
            .iter()
            .map(|(k, s)| (k.clone(), s.to_json()))
            .collect(),
    )
}

/// Writes the task table (task `i` has index `i`, text `tasks[i]`, name `names[i]`). The
/// names are a column of their own ([`keys::TASK_STELLAR_NAME`], null for a task without one),
/// written only when some task has a name, so a table of instructions alone is what it was.
pub(crate) fn write_tasks(path: &Path, tasks: &[String], names: &[Option<String>]) -> Result<()> {
    let named = names.iter().any(Option::is_some);
    let mut columns = vec![
        json!({"name": keys::TASK_INDEX, "field_name": keys::TASK_INDEX, "pandas_type": "int64", "numpy_type": "int64", "metadata": null}),
    ];
    if named {
        columns.push(json!({"name": keys::TASK_STELLAR_NAME, "field_name": keys::TASK_STELLAR_NAME, "pandas_type": "unicode", "numpy_type": "object", "metadata": null}));
    }
    columns.push(json!({"name": null, "field_name": keys::TASK_PANDAS_INDEX, "pandas_type": "unicode", "numpy_type": "object", "metadata": null}));
    // pandas metadata makes `pd.read_parquet` restore the text as the index, as LeRobot
    // writes and reads it.
    let pandas = json!({
        "index_columns": [keys::TASK_PANDAS_INDEX],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": columns,
        "attributes": {},
        "creator": {"library": "stellar-lerobot", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.3.3"
    })
    .to_string();
    let mut fields = vec![Field::new(keys::TASK_INDEX, DataType::Int64, true)];
    let mut cols: Vec<ArrayRef> = vec![Arc::new(Int64Array::from_iter_values(
        0..tasks.len() as i64,
    ))];
    if named {
        fields.push(Field::new(keys::TASK_STELLAR_NAME, DataType::Utf8, true));
        cols.push(Arc::new(
            (0..tasks.len())
                .map(|i| names.get(i).cloned().flatten())
                .collect::<StringArray>(),
        ));
    }
    fields.push(Field::new(keys::TASK_PANDAS_INDEX, DataType::Utf8, true));
    cols.push(Arc::new(StringArray::from_iter_values(tasks.iter())));
    let schema = Arc::new(Schema::new_with_metadata(
        fields,
        [("pandas".to_string(), pandas)].into_iter().collect(),
    ));
    write_parquet(path, schema, cols)
}

/// The episode-metadata table of `rows`, stored in episode-metadata file (`chunk`, `file`).
pub(crate) fn episodes_batch(
    path: &Path,
    cfg: &WriterConfig,
    rows: &[EpisodeRow],
    chunk: usize,
    file: usize,
) -> Result<RecordBatch> {
    let n = rows.len();
    let arrow_err = |source| Error::Arrow {
        path: path.to_path_buf(),
        source,
    };
    let int = |f: &dyn Fn(&EpisodeRow) -> usize| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|e| f(e) as i64),
        ))
    };
    let mut fields = vec![Field::new(keys::EPISODE_INDEX, DataType::Int64, true)];
    let mut cols = vec![int(&|e| e.index)];
    let task_offsets = OffsetBuffer::from_lengths(std::iter::repeat_n(1, n));
    let task_values = StringArray::from_iter_values(rows.iter().map(|e| e.task.as_str()));
    fields.push(Field::new(
        keys::EPISODE_TASKS,
        DataType::List(element(DataType::Utf8)),
        true,
    ));
    cols.push(Arc::new(
        ListArray::try_new(
            element(DataType::Utf8),
            task_offsets,
            Arc::new(task_values),
            None,
        )
        .map_err(arrow_err)?,
    ));
    for (name, f) in [
        (
            keys::EPISODE_LENGTH,
            (&|e: &EpisodeRow| e.length) as &dyn Fn(&EpisodeRow) -> usize,
        ),
        (keys::EP_DATA_CHUNK, &|e: &EpisodeRow| e.chunk),
        (keys::EP_DATA_FILE, &|e: &EpisodeRow| e.file),
        (keys::EP_FROM_INDEX, &|e: &EpisodeRow| e.from),
        (keys::EP_TO_INDEX, &|e: &EpisodeRow| e.from + e.length),
    ] {
        fields.push(Field::new(name, DataType::Int64, true));
        cols.push(int(f));
    }
    // Per-episode statistics of the numeric features, as list<double> columns.
    for (key, _) in numeric_features(cfg) {
        for (stat, pick) in ["min", "max", "mean", "std"].into_iter().zip(0..4) {
            let mut lens = Vec::with_capacity(n);
            let mut flat = Vec::new();
            for e in rows {
                let v = e
                    .stats
                    .get(&key)
                    .map(|s| s.summary()[pick].clone())
                    .unwrap_or_default();
                lens.push(v.len());
                flat.extend(v);
            }
            fields.push(Field::new(
                format!("stats/{key}/{stat}"),
                DataType::List(element(DataType::Float64)),
                true,
            ));
            cols.push(Arc::new(
                ListArray::try_new(
                    element(DataType::Float64),
                    OffsetBuffer::from_lengths(lens),
                    Arc::new(Float64Array::from(flat)),
                    None,
                )
                .map_err(arrow_err)?,
            ));
        }
        let counts: Vec<i64> = rows
            .iter()
            .map(|e| e.stats.get(&key).map_or(0, |s| s.count() as i64))
            .collect();
        fields.push(Field::new(
            format!("stats/{key}/count"),
            DataType::List(element(DataType::Int64)),
            true,
        ));
        cols.push(Arc::new(
            ListArray::try_new(
                element(DataType::Int64),
                OffsetBuffer::from_lengths(std::iter::repeat_n(1, n)),
                Arc::new(Int64Array::from(counts)),
                None,
            )
            .map_err(arrow_err)?,
        ));
    }
    for (i, c) in cfg
        .cameras
        .iter()
        .enumerate()
        .filter(|_| cfg.video.is_some())
    {
        let key = keys::image_key(&c.name);
        let at = |e: &EpisodeRow| e.videos.get(i).cloned();
        for (name, f) in [
            (
                keys::ep_video_chunk(&key),
                (&|v: VideoRef| v.chunk_index) as &dyn Fn(VideoRef) -> usize,
            ),
            (keys::ep_video_file(&key), &|v: VideoRef| v.file_index),
        ] {
            fields.push(Field::new(name, DataType::Int64, true));
            cols.push(Arc::new(Int64Array::from(
                rows.iter()
                    .map(|e| at(e).map(|v| f(v) as i64))
                    .collect::<Vec<_>>(),
            )));
        }
        for (name, f) in [
            (
                keys::ep_video_from(&key),
                (&|v: VideoRef| v.from_timestamp) as &dyn Fn(VideoRef) -> f64,
            ),
            (keys::ep_video_to(&key), &|v: VideoRef| v.to_timestamp),
        ] {
            fields.push(Field::new(name, DataType::Float64, true));
            cols.push(Arc::new(Float64Array::from(
                rows.iter().map(|e| at(e).map(f)).collect::<Vec<_>>(),
            )));
        }
    }
    fields.push(Field::new(keys::EP_META_CHUNK, DataType::Int64, true));
    cols.push(int(&|_| chunk));
    fields.push(Field::new(keys::EP_META_FILE, DataType::Int64, true));
    cols.push(int(&|_| file));
    fields.push(Field::new(
        keys::EP_STELLAR_SUCCESS,
        DataType::Boolean,
        true,
    ));
    cols.push(Arc::new(BooleanArray::from(
        rows.iter().map(|e| e.success).collect::<Vec<_>>(),
    )));
    fields.push(Field::new(keys::EP_STELLAR_METADATA, DataType::Utf8, true));
    cols.push(Arc::new(StringArray::from_iter_values(
        rows.iter().map(|e| e.metadata.as_str()),
    )));
    RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).map_err(arrow_err)
}

/// Writes `rows` as episode-metadata file (`chunk`, `file`) at `path`.
pub(crate) fn write_episodes(
    path: &Path,
    cfg: &WriterConfig,
    rows: &[EpisodeRow],
    chunk: usize,
    file: usize,
) -> Result<()> {
    let batch = episodes_batch(path, cfg, rows, chunk, file)?;
    write_parquet(path, batch.schema(), batch.columns().to_vec())
}

/// Writes one record batch as a parquet file and syncs it.
pub(crate) fn write_parquet(path: &Path, schema: SchemaRef, cols: Vec<ArrayRef>) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io("creating folder", dir))?;
    }
    let batch = RecordBatch::try_new(schema.clone(), cols).map_err(|source| Error::Arrow {
        path: path.to_path_buf(),
        source,
    })?;
    let file = File::create(path).map_err(io("creating parquet file", path))?;
    let perr = |source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    };
    let mut w = ArrowWriter::try_new(file, schema, None).map_err(perr)?;
    w.write(&batch).map_err(|source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    })?;
    let file = w.into_inner().map_err(|source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    })?;
    file.sync_all().map_err(io("syncing parquet file", path))
}

/// Writes `v` as pretty JSON and syncs it.
pub(crate) fn write_json(path: &Path, v: &Value) -> Result<()> {
    let text = serde_json::to_string_pretty(v).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_synced(path, text.as_bytes())
}

/// Writes `bytes` to `path` and syncs it.
pub(crate) fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io("creating folder", dir))?;
    }
    let mut f = File::create(path).map_err(io("creating file", path))?;
    f.write_all(bytes).map_err(io("writing file", path))?;
    f.sync_all().map_err(io("syncing file", path))
}
