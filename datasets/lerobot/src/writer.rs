//! The LeRobot v3.0 writer: episodes in, a dataset LeRobot's loader reads out.
//!
//! Layout written (LeRobot `datasets/utils.py` defaults): `meta/info.json`, `meta/stats.json`,
//! `meta/tasks.parquet` (task text as the pandas index), `meta/episodes/chunk-000/file-000.parquet`,
//! `data/chunk-XXX/file-XXX.parquet` (one row group per episode, rolled over at
//! `data_files_size_in_mb`). Cameras are `image` features: PNG bytes in a `{bytes, path}`
//! struct column, as Hugging Face `datasets.Image` stores them; no videos.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    Int64Array, ListArray, RecordBatch, StringArray, StructArray,
};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field, Fields, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use serde_json::{Value, json};
use stellar_data::{Episode, Error as DataError};

use crate::error::{Error, Result};
use crate::info::{TemplateValue, fill_template};
use crate::keys;
use crate::png_codec::encode_png;
use crate::stats::RunningStats;

/// One camera of the dataset.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraSpec {
    /// Camera name; the feature key is `observation.images.<name>`.
    pub name: String,
    /// Image height in pixels.
    pub height: usize,
    /// Image width in pixels.
    pub width: usize,
}

/// What the dataset holds.
#[derive(Clone, Debug)]
pub struct WriterConfig {
    /// Frames per second.
    pub fps: u32,
    /// Robot type written to `info.json`.
    pub robot_type: Option<String>,
    /// Names of the state dimensions (their count is the state width).
    pub state_names: Vec<String>,
    /// Names of the action dimensions (their count is the action width).
    pub action_names: Vec<String>,
    /// Cameras (RGB); empty for a state-only dataset.
    pub cameras: Vec<CameraSpec>,
    /// A data file is closed and the next begun once it exceeds this size (LeRobot: 100).
    pub data_file_size_mb: usize,
    /// Files per chunk folder (LeRobot: 1000).
    pub chunks_size: usize,
}

impl WriterConfig {
    /// A config with LeRobot's default file sizes.
    pub fn new(
        fps: u32,
        state_names: Vec<String>,
        action_names: Vec<String>,
        cameras: Vec<CameraSpec>,
    ) -> Self {
        Self {
            fps,
            robot_type: None,
            state_names,
            action_names,
            cameras,
            data_file_size_mb: 100,
            chunks_size: 1000,
        }
    }
}

/// What [`LeRobotWriter::finish`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WriteSummary {
    /// Dataset root.
    pub root: PathBuf,
    /// Episodes written.
    pub episodes: usize,
    /// Frames written.
    pub frames: usize,
    /// Distinct tasks.
    pub tasks: usize,
    /// Data files written.
    pub data_files: usize,
    /// Total bytes on disk under `root`.
    pub bytes: u64,
}

/// One episode-table row, kept until `finish`.
struct EpisodeRow {
    index: usize,
    task: String,
    length: usize,
    chunk: usize,
    file: usize,
    from: usize,
    success: Option<bool>,
    metadata: String,
    stats: BTreeMap<String, RunningStats>,
}

/// Streams episodes into a LeRobot v3.0 dataset.
pub struct LeRobotWriter {
    root: PathBuf,
    cfg: WriterConfig,
    schema: SchemaRef,
    tasks: Vec<String>,
    episodes: Vec<EpisodeRow>,
    data: Option<ArrowWriter<File>>,
    data_path: PathBuf,
    chunk: usize,
    file: usize,
    data_files: usize,
    frames: usize,
    stats: BTreeMap<String, RunningStats>,
}

fn io<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> Error + 'a {
    move |source| Error::Io {
        action,
        path: path.to_path_buf(),
        source,
    }
}

fn element(dt: DataType) -> Arc<Field> {
    Arc::new(Field::new("element", dt, true))
}

fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new(keys::IMAGE_BYTES, DataType::Binary, true),
        Field::new(keys::IMAGE_PATH, DataType::Utf8, true),
    ])
}

impl LeRobotWriter {
    /// Creates the dataset folder `root` (which must not exist or be empty).
    pub fn create(root: impl AsRef<Path>, cfg: WriterConfig) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        if root.exists() {
            let mut entries =
                std::fs::read_dir(&root).map_err(io("listing output folder", &root))?;
            if entries.next().is_some() {
                return Err(Error::format(
                    &root,
                    "output folder exists and is not empty",
                ));
            }
        }
        std::fs::create_dir_all(&root).map_err(io("creating output folder", &root))?;
        if cfg.fps == 0 || cfg.chunks_size == 0 {
            return Err(Error::format(&root, "fps and chunks_size must be positive"));
        }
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
        for c in &cfg.cameras {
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
        let hf = json!({ "info": { "features": hf_features(&cfg) } }).to_string();
        let schema = Arc::new(Schema::new_with_metadata(
            fields,
            [("huggingface".to_string(), hf)].into_iter().collect(),
        ));
        let mut stats = BTreeMap::new();
        for (k, dim) in numeric_features(&cfg) {
            stats.insert(k, RunningStats::new(dim));
        }
        for c in &cfg.cameras {
            stats.insert(keys::image_key(&c.name), RunningStats::new_image(3));
        }
        Ok(Self {
            root,
            cfg,
            schema,
            tasks: Vec::new(),
            episodes: Vec::new(),
            data: None,
            data_path: PathBuf::new(),
            chunk: 0,
            file: 0,
            data_files: 0,
            frames: 0,
            stats,
        })
    }

    /// Task index of `instruction`, adding it to the task table when new.
    fn task_index(&mut self, instruction: &str) -> usize {
        match self.tasks.iter().position(|t| t == instruction) {
            Some(i) => i,
            None => {
                self.tasks.push(instruction.to_string());
                self.tasks.len() - 1
            }
        }
    }

    fn check(&self, ep: &Episode) -> Result<()> {
        ep.validate()?;
        let shape = |what: &str, expected: usize, actual: usize| -> Result<()> {
            if expected == actual {
                Ok(())
            } else {
                Err(DataError::Shape {
                    what: format!("episode {} {what}", ep.index),
                    expected,
                    actual,
                }
                .into())
            }
        };
        let Some(f) = ep.frames.first() else {
            return Err(DataError::Episode {
                episode: ep.index,
                message: "has no frames".into(),
            }
            .into());
        };
        shape(keys::STATE, self.cfg.state_names.len(), f.state.len())?;
        shape(keys::ACTION, self.cfg.action_names.len(), f.action.len())?;
        // Frames keep cameras sorted by name; compare as sorted lists.
        let mut want: Vec<(&str, [usize; 3])> = self
            .cfg
            .cameras
            .iter()
            .map(|c| (c.name.as_str(), [c.height, c.width, 3]))
            .collect();
        want.sort();
        let have: Vec<(&str, [usize; 3])> = f
            .images
            .iter()
            .map(|(k, v)| (k.as_str(), v.shape()))
            .collect();
        if want != have {
            return Err(DataError::Episode {
                episode: ep.index,
                message: format!("cameras {have:?} differ from the dataset's {want:?}"),
            }
            .into());
        }
        Ok(())
    }

    fn open_data_file(&mut self) -> Result<()> {
        let rel = fill_template(
            keys::DATA_PATH_V30,
            &[
                ("chunk_index", TemplateValue::Int(self.chunk)),
                ("file_index", TemplateValue::Int(self.file)),
            ],
        )
        .ok_or_else(|| Error::format(&self.root, "bad data path template"))?;
        let path = self.root.join(rel);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io("creating data folder", dir))?;
        }
        let file = File::create(&path).map_err(io("creating data file", &path))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::default()))
            .build();
        let w = ArrowWriter::try_new(file, self.schema.clone(), Some(props)).map_err(|source| {
            Error::Parquet {
                path: path.clone(),
                source,
            }
        })?;
        self.data = Some(w);
        self.data_path = path;
        self.data_files += 1;
        Ok(())
    }

    fn close_data_file(&mut self) -> Result<()> {
        if let Some(w) = self.data.take() {
            w.close().map_err(|source| Error::Parquet {
                path: self.data_path.clone(),
                source,
            })?;
        }
        Ok(())
    }

    /// Validates and appends one episode (its task text becomes a task-table entry).
    /// Returns the episode's index in the written dataset.
    pub fn add_episode(&mut self, ep: &Episode) -> Result<usize> {
        self.check(ep)?;
        if self.data.is_none() {
            self.open_data_file()?;
        }
        let index = self.episodes.len();
        let task_index = self.task_index(&ep.task.instruction);
        let n = ep.frames.len();
        let from = self.frames;
        let mut ep_stats: BTreeMap<String, RunningStats> = self
            .stats
            .iter()
            .map(|(k, s)| {
                (
                    k.clone(),
                    if k.starts_with(keys::IMAGES_PREFIX) {
                        RunningStats::new_image(3)
                    } else {
                        RunningStats::new(s.summary()[0].len())
                    },
                )
            })
            .collect();
        let mut columns: Vec<ArrayRef> = Vec::with_capacity(self.schema.fields().len());
        let vec_col = |flat: Vec<f32>, dim: usize| -> Result<ArrayRef> {
            FixedSizeListArray::try_new(
                element(DataType::Float32),
                dim as i32,
                Arc::new(Float32Array::from(flat)),
                None,
            )
            .map(|a| Arc::new(a) as ArrayRef)
            .map_err(|source| Error::Arrow {
                path: self.data_path.clone(),
                source,
            })
        };
        let states: Vec<f32> = ep
            .frames
            .iter()
            .flat_map(|f| f.state.iter().copied())
            .collect();
        let actions: Vec<f32> = ep
            .frames
            .iter()
            .flat_map(|f| f.action.iter().copied())
            .collect();
        columns.push(vec_col(states, self.cfg.state_names.len())?);
        columns.push(vec_col(actions, self.cfg.action_names.len())?);
        for c in &self.cfg.cameras {
            let key = keys::image_key(&c.name);
            let mut pngs = Vec::with_capacity(n);
            for f in &ep.frames {
                let img = f.images.get(&c.name).ok_or_else(|| {
                    Error::from(DataError::Episode {
                        episode: ep.index,
                        message: format!("frame {} lacks camera {}", f.frame_index, c.name),
                    })
                })?;
                if let Some(s) = ep_stats.get_mut(&key) {
                    s.push_image(img.data(), 3);
                }
                pngs.push(encode_png(img).map_err(|m| Error::field(&self.data_path, &key, m))?);
            }
            let bytes = BinaryArray::from_iter_values(pngs.iter());
            let paths = StringArray::from(vec![None::<&str>; n]);
            let s =
                StructArray::try_new(image_fields(), vec![Arc::new(bytes), Arc::new(paths)], None)
                    .map_err(|source| Error::Arrow {
                        path: self.data_path.clone(),
                        source,
                    })?;
            columns.push(Arc::new(s));
        }
        let ts: Vec<f32> = ep.frames.iter().map(|f| f.timestamp).collect();
        columns.push(Arc::new(Float32Array::from(ts.clone())));
        columns.push(Arc::new(Int64Array::from_iter_values(
            (0..n).map(|i| i as i64),
        )));
        columns.push(Arc::new(Int64Array::from(vec![index as i64; n])));
        columns.push(Arc::new(Int64Array::from_iter_values(
            (from..from + n).map(|i| i as i64),
        )));
        columns.push(Arc::new(Int64Array::from(vec![task_index as i64; n])));
        for (i, f) in ep.frames.iter().enumerate() {
            let s64 = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>();
            let scalars = [
                (keys::STATE, s64(&f.state)),
                (keys::ACTION, s64(&f.action)),
                (keys::TIMESTAMP, vec![f64::from(f.timestamp)]),
                (keys::FRAME_INDEX, vec![i as f64]),
                (keys::EPISODE_INDEX, vec![index as f64]),
                (keys::INDEX, vec![(from + i) as f64]),
                (keys::TASK_INDEX, vec![task_index as f64]),
            ];
            for (k, v) in scalars {
                if let Some(s) = ep_stats.get_mut(k) {
                    s.push(&v);
                }
            }
        }
        let batch =
            RecordBatch::try_new(self.schema.clone(), columns).map_err(|source| Error::Arrow {
                path: self.data_path.clone(),
                source,
            })?;
        let data_path = self.data_path.clone();
        let w = self
            .data
            .as_mut()
            .ok_or_else(|| Error::format(&data_path, "data file not open"))?;
        let perr = |source| Error::Parquet {
            path: data_path.clone(),
            source,
        };
        w.write(&batch).map_err(perr)?;
        // One row group per episode keeps episode reads to whole row groups.
        w.flush().map_err(|source| Error::Parquet {
            path: data_path.clone(),
            source,
        })?;
        let (chunk, file) = (self.chunk, self.file);
        if w.bytes_written() >= self.cfg.data_file_size_mb * 1024 * 1024 {
            self.close_data_file()?;
            self.file += 1;
            if self.file >= self.cfg.chunks_size {
                self.file = 0;
                self.chunk += 1;
            }
        }
        for (k, s) in &ep_stats {
            if let Some(g) = self.stats.get_mut(k) {
                g.merge(s);
            }
        }
        let metadata = serde_json::to_string(&ep.metadata).map_err(|source| Error::Json {
            path: data_path.clone(),
            source,
        })?;
        self.episodes.push(EpisodeRow {
            index,
            task: ep.task.instruction.clone(),
            length: n,
            chunk,
            file,
            from,
            success: ep.success,
            metadata,
            stats: ep_stats,
        });
        self.frames += n;
        Ok(index)
    }

    /// Writes the metadata files and closes the dataset.
    pub fn finish(mut self) -> Result<WriteSummary> {
        self.close_data_file()?;
        let meta = self.root.join("meta");
        std::fs::create_dir_all(&meta).map_err(io("creating meta folder", &meta))?;
        self.write_tasks()?;
        self.write_episodes()?;
        let stats: serde_json::Map<String, Value> = self
            .stats
            .iter()
            .map(|(k, s)| (k.clone(), s.to_json()))
            .collect();
        write_json(&self.root.join(keys::STATS_PATH), &Value::Object(stats))?;
        write_json(&self.root.join(keys::INFO_PATH), &self.info_json())?;
        Ok(WriteSummary {
            bytes: dir_size(&self.root),
            root: self.root.clone(),
            episodes: self.episodes.len(),
            frames: self.frames,
            tasks: self.tasks.len(),
            data_files: self.data_files,
        })
    }

    fn info_json(&self) -> Value {
        let mut features = serde_json::Map::new();
        let vec_feature =
            |names: &[String]| json!({"dtype": "float32", "shape": [names.len()], "names": names});
        features.insert(keys::STATE.into(), vec_feature(&self.cfg.state_names));
        features.insert(keys::ACTION.into(), vec_feature(&self.cfg.action_names));
        for c in &self.cfg.cameras {
            features.insert(
                keys::image_key(&c.name),
                json!({"dtype": "image", "shape": [c.height, c.width, 3], "names": ["height", "width", "channels"]}),
            );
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
            "robot_type": self.cfg.robot_type,
            "total_episodes": self.episodes.len(),
            "total_frames": self.frames,
            "total_tasks": self.tasks.len(),
            "chunks_size": self.cfg.chunks_size,
            "data_files_size_in_mb": self.cfg.data_file_size_mb,
            "video_files_size_in_mb": 500,
            "fps": self.cfg.fps,
            "splits": {"train": format!("0:{}", self.episodes.len())},
            "data_path": keys::DATA_PATH_V30,
            "video_path": null,
            "features": features,
        })
    }

    fn write_tasks(&self) -> Result<()> {
        let path = self.root.join(keys::TASKS_PARQUET);
        // pandas metadata makes `pd.read_parquet` restore the text as the index, as LeRobot
        // writes and reads it.
        let pandas = json!({
            "index_columns": [keys::TASK_PANDAS_INDEX],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": keys::TASK_INDEX, "field_name": keys::TASK_INDEX, "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
                {"name": null, "field_name": keys::TASK_PANDAS_INDEX, "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
            ],
            "attributes": {},
            "creator": {"library": "stellar-lerobot", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.3.3"
        })
        .to_string();
        let schema = Arc::new(Schema::new_with_metadata(
            vec![
                Field::new(keys::TASK_INDEX, DataType::Int64, true),
                Field::new(keys::TASK_PANDAS_INDEX, DataType::Utf8, true),
            ],
            [("pandas".to_string(), pandas)].into_iter().collect(),
        ));
        let cols: Vec<ArrayRef> = vec![
            Arc::new(Int64Array::from_iter_values(0..self.tasks.len() as i64)),
            Arc::new(StringArray::from_iter_values(self.tasks.iter())),
        ];
        write_parquet(&path, schema, cols)
    }

    fn write_episodes(&self) -> Result<()> {
        let path = self.root.join(
            keys::EPISODES_PATH
                .replace("{chunk_index:03d}", "000")
                .replace("{file_index:03d}", "000"),
        );
        let n = self.episodes.len();
        let int = |f: &dyn Fn(&EpisodeRow) -> usize| -> ArrayRef {
            Arc::new(Int64Array::from_iter_values(
                self.episodes.iter().map(|e| f(e) as i64),
            ))
        };
        let mut fields = vec![Field::new(keys::EPISODE_INDEX, DataType::Int64, true)];
        let mut cols = vec![int(&|e| e.index)];
        let task_offsets = OffsetBuffer::from_lengths(std::iter::repeat_n(1, n));
        let task_values =
            StringArray::from_iter_values(self.episodes.iter().map(|e| e.task.as_str()));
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
            .map_err(|source| Error::Arrow {
                path: path.clone(),
                source,
            })?,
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
        for (key, _) in numeric_features(&self.cfg) {
            for (stat, pick) in ["min", "max", "mean", "std"].into_iter().zip(0..4) {
                let mut lens = Vec::with_capacity(n);
                let mut flat = Vec::new();
                for e in &self.episodes {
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
                    .map_err(|source| Error::Arrow {
                        path: path.clone(),
                        source,
                    })?,
                ));
            }
            let counts: Vec<i64> = self
                .episodes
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
                .map_err(|source| Error::Arrow {
                    path: path.clone(),
                    source,
                })?,
            ));
        }
        fields.push(Field::new(keys::EP_META_CHUNK, DataType::Int64, true));
        cols.push(int(&|_| 0));
        fields.push(Field::new(keys::EP_META_FILE, DataType::Int64, true));
        cols.push(int(&|_| 0));
        fields.push(Field::new(
            keys::EP_STELLAR_SUCCESS,
            DataType::Boolean,
            true,
        ));
        cols.push(Arc::new(BooleanArray::from(
            self.episodes.iter().map(|e| e.success).collect::<Vec<_>>(),
        )));
        fields.push(Field::new(keys::EP_STELLAR_METADATA, DataType::Utf8, true));
        cols.push(Arc::new(StringArray::from_iter_values(
            self.episodes.iter().map(|e| e.metadata.as_str()),
        )));
        write_parquet(&path, Arc::new(Schema::new(fields)), cols)
    }
}

/// The numeric features and their widths, in `info.json` order.
fn numeric_features(cfg: &WriterConfig) -> Vec<(String, usize)> {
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

/// Hugging Face `datasets` feature types of the data columns.
fn hf_features(cfg: &WriterConfig) -> Value {
    let list = |n: usize| json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": n, "_type": "List"});
    let mut m = serde_json::Map::new();
    m.insert(keys::STATE.into(), list(cfg.state_names.len()));
    m.insert(keys::ACTION.into(), list(cfg.action_names.len()));
    for c in &cfg.cameras {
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

fn write_parquet(path: &Path, schema: SchemaRef, cols: Vec<ArrayRef>) -> Result<()> {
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
    w.close().map_err(|source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(())
}

fn write_json(path: &Path, v: &Value) -> Result<()> {
    let text = serde_json::to_string_pretty(v).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })?;
    std::fs::write(path, text).map_err(io("writing JSON file", path))
}

/// Total size of the files under `dir`.
pub fn dir_size(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|it| {
            it.filter_map(|e| e.ok())
                .map(|e| {
                    let p = e.path();
                    if p.is_dir() {
                        dir_size(&p)
                    } else {
                        e.metadata().map(|m| m.len()).unwrap_or(0)
                    }
                })
                .sum()
        })
        .unwrap_or(0)
}
