//! The LeRobot v3.0 writer: episodes in, a dataset LeRobot's loader reads out; new datasets
//! ([`LeRobotWriter::create`]) and appends to existing ones ([`LeRobotWriter::append`]).
//!
//! Layout written (LeRobot `datasets/utils.py` defaults): `meta/info.json`, `meta/stats.json`,
//! `meta/tasks.parquet` (task text as the pandas index), `meta/episodes/chunk-CCC/file-FFF.parquet`
//! (one file per commit), `data/chunk-CCC/file-FFF.parquet` (one row group per episode, rolled
//! over at `data_files_size_in_mb`; every commit starts a new file). Cameras are `image`
//! features by default: PNG bytes in a `{bytes, path}` struct column, as Hugging Face
//! `datasets.Image` stores them. With [`WriterConfig::video`] they are `video` features as
//! LeRobot records them: one MP4 per camera beside each data file
//! (`videos/<key>/chunk-CCC/file-FFF.mp4`, same indices, opened and closed with it), every
//! episode of the data file concatenated in it, each episode's `from_timestamp` /
//! `to_timestamp` in the episode table, and `info.json`'s `video_path` and `video.*` info.
//!
//! Episodes become visible only at a [`LeRobotWriter::commit`], all at once, through one atomic
//! swap of `meta/` (protocol in `commit.rs`): at any moment Stellar's reader and LeRobot's
//! loader see the dataset of the last commit. Commit after every episode for per-episode
//! durability (an ingestion service), or once at the end ([`LeRobotWriter::finish`]).

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BinaryArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray,
    StructArray,
};
use arrow::datatypes::{DataType, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use serde_json::Value;
use stellar_data::{Episode, Error as DataError};

use crate::append::open_existing;
use crate::commit::{
    TMP_SUFFIX, begin_staging, lock_root, publish_staging, recover, remove_data_leftovers,
    sync_path,
};
use crate::error::{Error, Result};
use crate::info::{TemplateValue, fill_template};
use crate::keys;
use crate::meta::VideoRef;
use crate::meta_write::{
    EpisodeRow, data_schema, element, empty_stats, image_fields, info_json, io, set_totals,
    stats_json, write_episodes, write_json, write_synced, write_tasks,
};
use crate::png_codec::encode_png;
use crate::stats::RunningStats;
use stellar_video::{EncoderSettings, VideoEncoder};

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
    /// Files per chunk folder (LeRobot: 1000). An append keeps the dataset's value.
    pub chunks_size: usize,
    /// Store cameras as MP4 video with these settings (LeRobot's: AV1, CRF 30, GOP 2,
    /// [`EncoderSettings::lerobot`]); `None` stores PNG images in the data files. Frame `i` of
    /// an episode must then have timestamp `i / fps`, as LeRobot requires of video datasets.
    pub video: Option<EncoderSettings>,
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
            video: None,
        }
    }

    /// The same config with cameras stored as video (`None`: as PNG images).
    pub fn with_video(mut self, video: Option<EncoderSettings>) -> Self {
        self.video = video;
        self
    }
}

/// One camera's video file being written beside the open data file.
struct OpenVideo {
    /// Camera feature key.
    key: String,
    encoder: VideoEncoder,
    /// Final path (the encoder writes the temporary one).
    final_path: PathBuf,
}

/// What a [`LeRobotWriter::commit`] or [`LeRobotWriter::finish`] left on disk.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WriteSummary {
    /// Dataset root.
    pub root: PathBuf,
    /// Episodes in the dataset.
    pub episodes: usize,
    /// Frames in the dataset.
    pub frames: usize,
    /// Distinct tasks in the dataset.
    pub tasks: usize,
    /// Episodes this writer added (all of them for a new dataset).
    pub added_episodes: usize,
    /// Frames this writer added.
    pub added_frames: usize,
    /// Tasks this writer added to the task table.
    pub added_tasks: usize,
    /// Data files this writer wrote.
    pub data_files: usize,
    /// Total bytes on disk under `root`.
    pub bytes: u64,
}

/// Streams episodes into a LeRobot v3.0 dataset, new or existing. Episodes added since the
/// last commit are published by the next [`commit`](Self::commit); dropping the writer (or a
/// killed process) discards them, and the next append removes their files.
pub struct LeRobotWriter {
    root: PathBuf,
    cfg: WriterConfig,
    schema: SchemaRef,
    /// `info.json` of the next commit, counts aside (an append keeps the dataset's keys).
    info: Value,
    /// Every task's text, committed or not, in task-index order.
    tasks: Vec<String>,
    /// Every task's name (None for a task known by its text alone), beside `tasks`.
    task_names: Vec<Option<String>>,
    /// Aggregated statistics of every frame, committed or not.
    stats: BTreeMap<String, RunningStats>,
    /// Episodes, frames and tasks in the last commit.
    committed_episodes: usize,
    committed_frames: usize,
    committed_tasks: usize,
    /// The same counts when the writer was opened.
    initial: (usize, usize, usize),
    /// Whether `meta/` exists (it does not before a new dataset's first commit).
    has_meta: bool,
    /// Episodes added since the last commit.
    pending: Vec<EpisodeRow>,
    /// Closed data files of the pending episodes: (temporary path, final path).
    pending_files: Vec<(PathBuf, PathBuf)>,
    /// Extra files to publish in `meta/` with the next commit (relative path, contents).
    staged_meta: BTreeMap<String, Vec<u8>>,
    data: Option<ArrowWriter<File>>,
    /// Video files of the open data file, one per camera in `cfg.cameras` order (video mode).
    videos: Vec<OpenVideo>,
    /// Temporary and final path of the open data file.
    data_path: PathBuf,
    data_final: PathBuf,
    /// (chunk, file) of the next data file to open.
    chunk: usize,
    file: usize,
    /// (chunk, file) of the next episode-metadata file.
    ep_chunk: usize,
    ep_file: usize,
    /// Frames in the dataset including the pending episodes.
    frames: usize,
    data_files: usize,
    /// Set when a commit failed half way: the dataset is intact, this writer is not.
    poisoned: bool,
    /// Holds the folder lock for the writer's life.
    _lock: File,
}

/// The (chunk, file) after `at`, rolling over at `chunks_size` files per chunk.
fn next_index(at: Option<(usize, usize)>, chunks_size: usize) -> (usize, usize) {
    match at {
        None => (0, 0),
        Some((c, f)) if f + 1 >= chunks_size => (c + 1, 0),
        Some((c, f)) => (c, f + 1),
    }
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
                    "output folder exists and is not empty (a dataset is added to by appending, not by creating it again)",
                ));
            }
        }
        if cfg.fps == 0 || cfg.chunks_size == 0 {
            return Err(Error::format(&root, "fps and chunks_size must be positive"));
        }
        std::fs::create_dir_all(&root).map_err(io("creating output folder", &root))?;
        let lock = lock_root(&root)?;
        Ok(Self {
            schema: data_schema(&cfg),
            info: info_json(&cfg),
            stats: empty_stats(&cfg),
            root,
            cfg,
            tasks: Vec::new(),
            task_names: Vec::new(),
            committed_episodes: 0,
            committed_frames: 0,
            committed_tasks: 0,
            initial: (0, 0, 0),
            has_meta: false,
            pending: Vec::new(),
            pending_files: Vec::new(),
            staged_meta: BTreeMap::new(),
            data: None,
            videos: Vec::new(),
            data_path: PathBuf::new(),
            data_final: PathBuf::new(),
            chunk: 0,
            file: 0,
            ep_chunk: 0,
            ep_file: 0,
            frames: 0,
            data_files: 0,
            poisoned: false,
            _lock: lock,
        })
    }

    /// Opens the v3.0 dataset at `root` (written by this writer) to append episodes and tasks.
    ///
    /// The dataset must hold exactly the features `cfg` describes (fps, state and action
    /// names, cameras and their shapes, no videos; `robot_type` when `cfg` sets one) and the
    /// tables this writer writes; any difference is an error naming the file and the field.
    /// Episode, frame and task indices continue from the dataset's; a task already in the
    /// task table keeps its index. First removes what an interrupted earlier write left
    /// (uncommitted data files and metadata); the committed dataset is never changed before
    /// [`commit`](Self::commit).
    pub fn append(root: impl AsRef<Path>, mut cfg: WriterConfig) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        if !root.is_dir() {
            return Err(Error::format(&root, "no dataset folder to append to"));
        }
        let lock = lock_root(&root)?;
        recover(&root)?;
        let existing = open_existing(&root, &cfg)?;
        remove_data_leftovers(&root, existing.last_data)?;
        cfg.chunks_size = existing.chunks_size;
        let (chunk, file) = next_index(existing.last_data, cfg.chunks_size);
        let (ep_chunk, ep_file) = next_index(existing.last_episodes_file, cfg.chunks_size);
        let mut stats = empty_stats(&cfg);
        for (k, s) in existing.stats {
            stats.insert(k, s);
        }
        let counts = (existing.episodes, existing.frames, existing.tasks.len());
        Ok(Self {
            schema: data_schema(&cfg),
            info: existing.info,
            stats,
            root,
            cfg,
            tasks: existing.tasks,
            task_names: existing.task_names,
            committed_episodes: counts.0,
            committed_frames: counts.1,
            committed_tasks: counts.2,
            initial: counts,
            has_meta: true,
            pending: Vec::new(),
            pending_files: Vec::new(),
            staged_meta: BTreeMap::new(),
            data: None,
            videos: Vec::new(),
            data_path: PathBuf::new(),
            data_final: PathBuf::new(),
            chunk,
            file,
            ep_chunk,
            ep_file,
            frames: counts.1,
            data_files: 0,
            poisoned: false,
            _lock: lock,
        })
    }

    /// Dataset root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Task texts in task-index order, including tasks of episodes not yet committed.
    pub fn tasks(&self) -> &[String] {
        &self.tasks
    }

    /// Task names beside [`tasks`](Self::tasks) (None for a task known by its text alone).
    pub fn task_names(&self) -> &[Option<String>] {
        &self.task_names
    }

    /// Episodes in the last commit (for an append: including the dataset's earlier ones).
    pub fn committed_episodes(&self) -> usize {
        self.committed_episodes
    }

    /// Episodes added since the last commit.
    pub fn pending_episodes(&self) -> usize {
        self.pending.len()
    }

    /// Files (data, and videos beside them) closed since the last commit because the data
    /// file reached `data_file_size_mb`: complete files waiting for the next commit.
    pub fn closed_data_files(&self) -> usize {
        self.pending_files.len()
    }

    /// Adds (or replaces) a file `meta/<name>` to publish with the next commit, atomically
    /// with the episodes (e.g. an exporter's report). `name` is a relative path inside
    /// `meta/` and must not name a file the writer owns.
    pub fn stage_meta_file(&mut self, name: &str, contents: Vec<u8>) -> Result<()> {
        let rel = Path::new(name);
        let owned = [
            keys::INFO_PATH,
            keys::STATS_PATH,
            keys::TASKS_PARQUET,
            keys::EPISODES_DIR,
        ]
        .iter()
        .any(|k| {
            Path::new(k)
                .strip_prefix("meta")
                .is_ok_and(|k| rel.starts_with(k))
        });
        let plain = rel
            .components()
            .all(|c| matches!(c, std::path::Component::Normal(_)));
        if name.is_empty() || !plain || owned {
            return Err(Error::format(
                self.root.join("meta").join(name),
                "staged metadata files must be plain relative paths the writer does not own",
            ));
        }
        self.staged_meta.insert(name.to_string(), contents);
        Ok(())
    }

    fn usable(&self) -> Result<()> {
        if self.poisoned {
            return Err(Error::format(
                &self.root,
                "an earlier commit of this writer failed; open the dataset again with LeRobotWriter::append",
            ));
        }
        Ok(())
    }

    /// Task index of the task with `instruction` and `name`, adding it to the task table when
    /// new. Tasks are told apart by name: two scenes that share an instruction (LIBERO-90's)
    /// stay two tasks. A named task is also the table's unnamed task of the same text (a
    /// dataset written before names were kept, appended to), and a task without a name is
    /// the first of the table's tasks with its text, named or not (a fleet upload knows the
    /// instruction only).
    fn task_index(&mut self, instruction: &str, name: Option<&str>) -> usize {
        let same_text = |i: &usize| self.tasks[*i] == instruction;
        let found = match name {
            Some(n) => (0..self.tasks.len())
                .filter(same_text)
                .find(|&i| self.task_names[i].as_deref() == Some(n))
                .or_else(|| {
                    (0..self.tasks.len())
                        .filter(same_text)
                        .find(|&i| self.task_names[i].is_none())
                }),
            None => (0..self.tasks.len()).find(same_text),
        };
        match found {
            Some(i) => i,
            None => {
                self.tasks.push(instruction.to_string());
                self.task_names.push(name.map(str::to_string));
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
        if self.cfg.video.is_some() && !self.cfg.cameras.is_empty() {
            // Checked up front: a video file cannot take back the frames of a half-added episode.
            let dt = 1.0 / f64::from(self.cfg.fps);
            for (i, f) in ep.frames.iter().enumerate() {
                let have: Vec<(&str, [usize; 3])> = f
                    .images
                    .iter()
                    .map(|(k, v)| (k.as_str(), v.shape()))
                    .collect();
                if have != want {
                    return Err(DataError::Episode {
                        episode: ep.index,
                        message: format!(
                            "frame {i}: cameras {have:?} differ from the dataset's {want:?}"
                        ),
                    }
                    .into());
                }
                if (f64::from(f.timestamp) - i as f64 * dt).abs() > 1e-4 {
                    return Err(DataError::Episode {
                        episode: ep.index,
                        message: format!(
                            "frame {i}: timestamp {} s, a video dataset needs frame i at i / fps = {:.6} s",
                            f.timestamp,
                            i as f64 * dt
                        ),
                    }
                    .into());
                }
            }
        }
        Ok(())
    }

    /// Validates and adds one episode (its task text becomes a task-table entry when new).
    /// Returns the episode's index in the dataset; it is published by the next commit.
    pub fn add_episode(&mut self, ep: &Episode) -> Result<usize> {
        self.usable()?;
        self.check(ep)?;
        if self.data.is_none() {
            self.open_data_file()?;
        }
        let index = self.committed_episodes + self.pending.len();
        let task_index = self.task_index(&ep.task.instruction, ep.task.name.as_deref());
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
        let videos = self.encode_videos(ep, &mut ep_stats)?;
        for c in self.cfg.cameras.iter().filter(|_| self.cfg.video.is_none()) {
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
        self.pending.push(EpisodeRow {
            index,
            task: ep.task.instruction.clone(),
            length: n,
            chunk,
            file,
            from,
            success: ep.success,
            metadata,
            stats: ep_stats,
            videos,
        });
        self.frames += n;
        stellar_data::crash_point("lerobot-after-episode");
        Ok(index)
    }

    /// Video mode: appends the episode's frames to each camera's open video file and returns
    /// where they sit; image statistics are gathered on the way. No-op for image datasets.
    fn encode_videos(
        &mut self,
        ep: &Episode,
        ep_stats: &mut BTreeMap<String, RunningStats>,
    ) -> Result<Vec<VideoRef>> {
        if self.cfg.video.is_none() {
            return Ok(Vec::new());
        }
        let fps = f64::from(self.cfg.fps);
        let (chunk, file) = (self.chunk, self.file);
        let mut refs = Vec::with_capacity(self.cfg.cameras.len());
        for (c, v) in self.cfg.cameras.iter().zip(self.videos.iter_mut()) {
            let key = keys::image_key(&c.name);
            let images: Vec<&stellar_data::Image> = ep
                .frames
                .iter()
                .filter_map(|f| f.images.get(&c.name))
                .collect();
            if let Some(s) = ep_stats.get_mut(&key) {
                for img in &images {
                    s.push_image(img.data(), 3);
                }
            }
            let from = v.encoder.frames();
            // A failed encode leaves frames of this episode in the file: unusable writer.
            self.poisoned = true;
            v.encoder
                .push_all(images.iter().copied())
                .map_err(|source| Error::Video {
                    feature: key.clone(),
                    source,
                })?;
            self.poisoned = false;
            refs.push(VideoRef {
                chunk_index: chunk,
                file_index: file,
                from_timestamp: from as f64 / fps,
                to_timestamp: v.encoder.frames() as f64 / fps,
            });
        }
        Ok(refs)
    }

    /// Video mode: opens one video file per camera beside data file (`chunk`, `file`).
    fn open_video_files(&mut self) -> Result<()> {
        let Some(settings) = self.cfg.video.clone() else {
            return Ok(());
        };
        for c in &self.cfg.cameras {
            let key = keys::image_key(&c.name);
            let rel = fill_template(
                keys::VIDEO_PATH_V30,
                &[
                    ("video_key", TemplateValue::Str(&key)),
                    ("chunk_index", TemplateValue::Int(self.chunk)),
                    ("file_index", TemplateValue::Int(self.file)),
                ],
            )
            .ok_or_else(|| Error::format(&self.root, "bad video path template"))?;
            let final_path = self.root.join(rel);
            // Uncommitted, like data files: LeRobot only ever opens the names the table lists.
            let path = PathBuf::from(format!("{}{TMP_SUFFIX}", final_path.display()));
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir).map_err(io("creating video folder", dir))?;
            }
            let encoder = VideoEncoder::create(&path, c.width, c.height, self.cfg.fps, &settings)
                .map_err(|source| Error::Video {
                feature: key.clone(),
                source,
            })?;
            self.videos.push(OpenVideo {
                key,
                encoder,
                final_path,
            });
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
        let final_path = self.root.join(rel);
        // Uncommitted: no reader globs this name (LeRobot's loader takes `data/*/*.parquet`).
        let path = PathBuf::from(format!("{}{TMP_SUFFIX}", final_path.display()));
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
        self.data_final = final_path;
        self.data_files += 1;
        let opened = self.open_video_files();
        if opened.is_err() {
            // The data file is open without its videos: this writer cannot go on.
            self.poisoned = true;
        }
        opened
    }

    /// Finishes the open data file, syncs it and queues it for the next commit.
    fn close_data_file(&mut self) -> Result<()> {
        if let Some(w) = self.data.take() {
            let f = w.into_inner().map_err(|source| Error::Parquet {
                path: self.data_path.clone(),
                source,
            })?;
            f.sync_all()
                .map_err(io("syncing data file", &self.data_path))?;
            self.pending_files
                .push((self.data_path.clone(), self.data_final.clone()));
            for v in std::mem::take(&mut self.videos) {
                let tmp = v.encoder.path().to_path_buf();
                v.encoder.finish().map_err(|source| Error::Video {
                    feature: v.key,
                    source,
                })?;
                File::open(&tmp)
                    .and_then(|f| f.sync_all())
                    .map_err(io("syncing video file", &tmp))?;
                self.pending_files.push((tmp, v.final_path));
            }
            (self.chunk, self.file) =
                next_index(Some((self.chunk, self.file)), self.cfg.chunks_size);
        }
        Ok(())
    }

    /// Publishes every episode added since the last commit (and the staged metadata files),
    /// atomically: readers see all of them or none, and a kill at any point leaves either the
    /// previous dataset or the new one. Everything is synced to disk before this returns.
    /// A new dataset's first commit creates `meta/`, even with no episodes.
    pub fn commit(&mut self) -> Result<WriteSummary> {
        self.usable()?;
        if self.has_meta && self.pending.is_empty() && self.staged_meta.is_empty() {
            return Ok(self.summary());
        }
        self.poisoned = true;
        self.close_data_file()?;
        let mut dirs = Vec::new();
        for (tmp, fin) in &self.pending_files {
            std::fs::rename(tmp, fin).map_err(io("renaming data file", tmp))?;
            if let Some(d) = fin.parent()
                && !dirs.contains(&d.to_path_buf())
            {
                dirs.push(d.to_path_buf());
            }
        }
        for d in &dirs {
            sync_path(d)?;
        }
        let episodes_rel = keys::EPISODES_PATH
            .replace("{chunk_index:03d}", &format!("{:03}", self.ep_chunk))
            .replace("{file_index:03d}", &format!("{:03}", self.ep_file));
        let in_meta = |p: &str| -> PathBuf {
            Path::new(p)
                .strip_prefix("meta")
                .map(Path::to_path_buf)
                .unwrap_or_else(|_| PathBuf::from(p))
        };
        let mut replaced: Vec<PathBuf> = [keys::INFO_PATH, keys::STATS_PATH, keys::TASKS_PARQUET]
            .iter()
            .map(|p| in_meta(p))
            .collect();
        replaced.extend(self.staged_meta.keys().map(PathBuf::from));
        let staging = begin_staging(&self.root, &replaced)?;
        // A new dataset gets its first episode-metadata file even when empty: readers expect one.
        let new_episodes_file = !self.pending.is_empty() || !self.has_meta;
        if new_episodes_file {
            write_episodes(
                &staging.join(in_meta(&episodes_rel)),
                &self.cfg,
                &self.pending,
                self.ep_chunk,
                self.ep_file,
            )?;
        }
        write_tasks(
            &staging.join(in_meta(keys::TASKS_PARQUET)),
            &self.tasks,
            &self.task_names,
        )?;
        write_json(
            &staging.join(in_meta(keys::STATS_PATH)),
            &stats_json(&self.stats),
        )?;
        for (name, bytes) in &self.staged_meta {
            write_synced(&staging.join(name), bytes)?;
        }
        let episodes = self.committed_episodes + self.pending.len();
        let mut info = self.info.clone();
        set_totals(&mut info, episodes, self.frames, self.tasks.len());
        write_json(&staging.join(in_meta(keys::INFO_PATH)), &info)?;
        publish_staging(&self.root)?;
        // Committed.
        self.has_meta = true;
        self.committed_episodes = episodes;
        self.committed_frames = self.frames;
        self.committed_tasks = self.tasks.len();
        if new_episodes_file {
            (self.ep_chunk, self.ep_file) =
                next_index(Some((self.ep_chunk, self.ep_file)), self.cfg.chunks_size);
        }
        self.pending.clear();
        self.pending_files.clear();
        self.staged_meta.clear();
        self.poisoned = false;
        Ok(self.summary())
    }

    fn summary(&self) -> WriteSummary {
        WriteSummary {
            bytes: dir_size(&self.root),
            root: self.root.clone(),
            episodes: self.committed_episodes,
            frames: self.committed_frames,
            tasks: self.committed_tasks,
            added_episodes: self.committed_episodes - self.initial.0,
            added_frames: self.committed_frames - self.initial.1,
            added_tasks: self.committed_tasks - self.initial.2,
            data_files: self.data_files,
        }
    }

    /// Commits what is pending and closes the writer.
    pub fn finish(mut self) -> Result<WriteSummary> {
        self.commit()
    }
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
