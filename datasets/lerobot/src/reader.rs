//! The LeRobot reader: opens a v3.0 or v2.x dataset and streams its episodes lazily.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use arrow::array::RecordBatch;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, RowSelection, RowSelector};
use stellar_data::{DType, DatasetSpec, Episode, EpisodeSource, FeatureSpec, Frame, Task};

use crate::columns::{column, f32_column, f32_rows, i64_column, image_column};
use crate::error::{Error, Result};
use crate::info::{Info, TemplateValue, Version, fill_template};
use crate::keys;
use crate::meta::{EpisodeMeta, load_episodes, load_tasks};
use crate::parquet_io::open_builder;
use crate::video_frames::{VideoCache, VideoRequest};

/// How the reader treats video features.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum VideoMode {
    /// Decode every video feature into the frames' images (an episode whose video is missing,
    /// corrupt or lacks one of its frames fails to read, naming the file and the feature).
    #[default]
    Decode,
    /// Leave video features out: frames carry images of `image` features only. For datasets
    /// shipped without their videos, or to read the tabular data fast.
    Skip,
}

/// Reader options ([`LeRobotDataset::open_with`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReadOptions {
    /// What to do with video features.
    pub videos: VideoMode,
    /// How far (seconds) a frame's `from_timestamp + timestamp` may lie from the presentation
    /// time of the decoded frame it is given (LeRobot's `tolerance_s`, default 1e-4).
    pub tolerance_s: f64,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            videos: VideoMode::Decode,
            tolerance_s: 1e-4,
        }
    }
}

/// Whether a declared video file exists (listed at open; decoding happens per episode).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VideoStatus {
    /// Video feature key.
    pub key: String,
    /// Expected file.
    pub path: PathBuf,
    /// Whether the file exists.
    pub exists: bool,
}

/// An opened LeRobot dataset (v3.0 or v2.x). Opening reads only metadata; frames are read
/// episode by episode through [`LeRobotDataset::read_episode`] or [`LeRobotDataset::stream`].
#[derive(Debug)]
pub struct LeRobotDataset {
    root: PathBuf,
    info: Info,
    version: Version,
    spec: DatasetSpec,
    episodes: Vec<EpisodeMeta>,
    tasks: BTreeMap<usize, Task>,
    state: Option<FeatureSpec>,
    action: Option<FeatureSpec>,
    images: Vec<FeatureSpec>,
    /// Video features that are decoded ([`VideoMode::Decode`]); empty under `Skip`.
    video_features: Vec<FeatureSpec>,
    videos: Vec<VideoStatus>,
    options: ReadOptions,
    /// First global frame index of each (chunk, file) data file, for row offsets.
    file_start: BTreeMap<(usize, usize), usize>,
    /// Video files kept open between [`LeRobotDataset::read_episode`] calls (consecutive
    /// episodes of a v3.0 dataset share them); a call that finds it in use decodes with
    /// files of its own.
    video_cache: Mutex<VideoCache>,
}

impl LeRobotDataset {
    /// Opens the dataset at `root` with the default options (videos decoded, LeRobot's
    /// tolerance): info, tasks, episode table; lists declared videos.
    pub fn open(root: impl AsRef<Path>) -> Result<Self> {
        Self::open_with(root, ReadOptions::default())
    }

    /// Opens the dataset at `root` with `options`.
    pub fn open_with(root: impl AsRef<Path>, options: ReadOptions) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        let info = Info::load(&root)?;
        let version = info.version(&root)?;
        let features = info.feature_specs(&root)?;
        let video_keys: Vec<String> = features
            .iter()
            .filter(|f| f.dtype == DType::Video)
            .map(|f| f.key.clone())
            .collect();
        let task_list = load_tasks(&root, version)?;
        let episodes = load_episodes(&root, version, info.chunks_size, &video_keys)?;
        let find = |k: &str| features.iter().find(|f| f.key == k).cloned();
        let state = find(keys::STATE);
        let action = find(keys::ACTION);
        for f in [&state, &action].into_iter().flatten() {
            if f.shape.len() != 1 {
                return Err(Error::field(
                    root.join(keys::INFO_PATH),
                    format!("features.{}", f.key),
                    format!("expected a 1-d shape, found {:?}", f.shape),
                ));
            }
        }
        let images: Vec<FeatureSpec> = features
            .iter()
            .filter(|f| f.dtype == DType::Image)
            .cloned()
            .collect();
        let video_features: Vec<FeatureSpec> = match options.videos {
            VideoMode::Decode => features
                .iter()
                .filter(|f| f.dtype == DType::Video)
                .cloned()
                .collect(),
            VideoMode::Skip => Vec::new(),
        };
        for f in &video_features {
            if !matches!(f.shape.as_slice(), [_, _, 3]) {
                return Err(Error::field(
                    root.join(keys::INFO_PATH),
                    format!("features.{}", f.key),
                    format!(
                        "expected a [height, width, 3] video shape, found {:?}",
                        f.shape
                    ),
                ));
            }
        }
        let mut file_start = BTreeMap::new();
        for e in &episodes {
            let s = file_start
                .entry((e.data_chunk, e.data_file))
                .or_insert(e.from_index);
            *s = (*s).min(e.from_index);
        }
        let mut ds = Self {
            spec: DatasetSpec {
                fps: info.fps as f32,
                robot_type: info.robot_type.clone(),
                features,
                tasks: task_list.clone(),
                num_episodes: episodes.len(),
                num_frames: episodes.iter().map(|e| e.length).sum(),
            },
            tasks: task_list.into_iter().map(|t| (t.index, t)).collect(),
            root,
            info,
            version,
            episodes,
            state,
            action,
            images,
            video_features,
            videos: Vec::new(),
            options,
            file_start,
            video_cache: Mutex::default(),
        };
        ds.videos = ds.check_videos(&video_keys);
        ds.assign_episode_tasks()?;
        Ok(ds)
    }

    /// Sets every episode's [`EpisodeMeta::task_index`]: from its text where one task has it;
    /// where several do (tasks told apart by name), from the `task_index` of the episode's
    /// first frame, reading that one column of the data files concerned.
    fn assign_episode_tasks(&mut self) -> Result<()> {
        let mut by_text: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
        for t in self.tasks.values() {
            by_text
                .entry(t.instruction.as_str())
                .or_default()
                .push(t.index);
        }
        let mut shared = Vec::new();
        let mut found = Vec::with_capacity(self.episodes.len());
        for (p, ep) in self.episodes.iter().enumerate() {
            let candidates = ep.tasks.first().and_then(|t| by_text.get(t.as_str()));
            found.push(match candidates.map(Vec::as_slice) {
                Some([one]) => Some(*one),
                Some([_, _, ..]) => {
                    shared.push(p);
                    None
                }
                _ => None,
            });
        }
        // One read of the task_index column per data file holding such episodes.
        let mut columns: BTreeMap<PathBuf, Vec<i64>> = BTreeMap::new();
        for &p in &shared {
            let ep = &self.episodes[p];
            let path = self.data_file(ep)?;
            if !columns.contains_key(&path) {
                let mut all = Vec::new();
                for b in crate::parquet_io::read_columns(&path, &|n| n == keys::TASK_INDEX)? {
                    let c = column(&b, &path, keys::TASK_INDEX)?;
                    all.extend(i64_column(c, &path, keys::TASK_INDEX, all.len())?);
                }
                columns.insert(path.clone(), all);
            }
            let row = self.row_offset(ep);
            let ti = columns[&path].get(row).copied().ok_or_else(|| {
                Error::format(
                    &path,
                    format!(
                        "episode {} starts at row {row}, past the file's end",
                        ep.episode_index
                    ),
                )
            })?;
            let known = usize::try_from(ti)
                .ok()
                .filter(|t| self.tasks.contains_key(t))
                .ok_or_else(|| {
                    Error::field(
                        &path,
                        keys::TASK_INDEX,
                        format!(
                            "row {row} (episode {}): task_index {ti} is not in the task table",
                            ep.episode_index
                        ),
                    )
                })?;
            found[p] = Some(known);
        }
        for (ep, t) in self.episodes.iter_mut().zip(found) {
            ep.task_index = t;
        }
        Ok(())
    }

    /// Positions in the episode table of `task`'s episodes: those whose task is the table's
    /// task `task.index` when that is `task` (same text and name), else those with its text.
    pub fn episodes_of(&self, task: &Task) -> Vec<usize> {
        let indexed = self
            .tasks
            .get(&task.index)
            .is_some_and(|t| t.instruction == task.instruction && t.name == task.name);
        self.episodes
            .iter()
            .enumerate()
            .filter(|(_, e)| match e.task_index {
                Some(i) if indexed => i == task.index,
                _ => e.tasks.contains(&task.instruction),
            })
            .map(|(p, _)| p)
            .collect()
    }

    /// Dataset root folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The parsed `meta/info.json`.
    pub fn info(&self) -> &Info {
        &self.info
    }

    /// Layout generation.
    pub fn version(&self) -> Version {
        self.version
    }

    /// Features, tasks and counts.
    pub fn spec(&self) -> &DatasetSpec {
        &self.spec
    }

    /// The episode table.
    pub fn episodes(&self) -> &[EpisodeMeta] {
        &self.episodes
    }

    /// Declared video files and whether each exists.
    pub fn video_status(&self) -> &[VideoStatus] {
        &self.videos
    }

    /// The options the dataset was opened with.
    pub fn options(&self) -> ReadOptions {
        self.options
    }

    /// Human-readable notes on what is read and what is not (missing or undecoded videos,
    /// count mismatches). Empty when everything declared is read.
    pub fn warnings(&self) -> Vec<String> {
        let skip = self.options.videos == VideoMode::Skip;
        let mut out = Vec::new();
        let mut by_key: BTreeMap<&str, (usize, usize, Option<&Path>)> = BTreeMap::new();
        for v in &self.videos {
            let e = by_key.entry(&v.key).or_insert((0, 0, None));
            e.0 += 1;
            if !v.exists {
                e.1 += 1;
                e.2.get_or_insert(&v.path);
            }
        }
        for (key, (total, missing, first)) in by_key {
            match first {
                Some(p) if skip => out.push(format!(
                    "video feature `{key}`: {missing} of {total} declared video files missing (first: {}); not decoded (VideoMode::Skip), frames carry no `{key}` images",
                    p.display()
                )),
                Some(p) => out.push(format!(
                    "video feature `{key}`: {missing} of {total} declared video files missing (first: {}); reading an episode that needs one fails (VideoMode::Skip reads the tabular data alone)",
                    p.display()
                )),
                None if skip => out.push(format!(
                    "video feature `{key}`: {total} video files present but not decoded (VideoMode::Skip); frames carry no `{key}` images"
                )),
                None => {}
            }
        }
        if self.info.total_episodes != self.episodes.len() {
            out.push(format!(
                "info.json declares {} episodes, the episode table has {}",
                self.info.total_episodes,
                self.episodes.len()
            ));
        }
        if self.info.total_frames != self.spec.num_frames {
            out.push(format!(
                "info.json declares {} frames, the episode table sums to {}",
                self.info.total_frames, self.spec.num_frames
            ));
        }
        out
    }

    fn check_videos(&self, video_keys: &[String]) -> Vec<VideoStatus> {
        let mut seen = std::collections::BTreeSet::new();
        let mut out = Vec::new();
        for key in video_keys {
            for e in &self.episodes {
                let Some(path) = self.video_file(key, e) else {
                    continue;
                };
                if seen.insert(path.clone()) {
                    out.push(VideoStatus {
                        key: key.clone(),
                        exists: path.is_file(),
                        path,
                    });
                }
            }
        }
        out
    }

    /// The video file holding `ep`'s frames of video feature `key` (None without a
    /// `video_path` template in `info.json`).
    pub fn video_file(&self, key: &str, ep: &EpisodeMeta) -> Option<PathBuf> {
        let template = self.info.video_path.as_deref()?;
        let rel = match self.version {
            Version::V3 => {
                let (c, f) = ep
                    .videos
                    .get(key)
                    .map_or((0, 0), |v| (v.chunk_index, v.file_index));
                fill_template(
                    template,
                    &[
                        ("video_key", TemplateValue::Str(key)),
                        ("chunk_index", TemplateValue::Int(c)),
                        ("file_index", TemplateValue::Int(f)),
                    ],
                )
            }
            Version::V2 => fill_template(
                template,
                &[
                    ("video_key", TemplateValue::Str(key)),
                    ("episode_chunk", TemplateValue::Int(ep.data_chunk)),
                    ("episode_index", TemplateValue::Int(ep.episode_index)),
                ],
            ),
        }?;
        Some(self.root.join(rel))
    }

    /// The parquet file holding `ep`'s frames.
    pub fn data_file(&self, ep: &EpisodeMeta) -> Result<PathBuf> {
        let vars = match self.version {
            Version::V3 => vec![
                ("chunk_index", TemplateValue::Int(ep.data_chunk)),
                ("file_index", TemplateValue::Int(ep.data_file)),
            ],
            Version::V2 => vec![
                ("episode_chunk", TemplateValue::Int(ep.data_chunk)),
                ("episode_index", TemplateValue::Int(ep.episode_index)),
            ],
        };
        fill_template(&self.info.data_path, &vars)
            .map(|rel| self.root.join(rel))
            .ok_or_else(|| {
                Error::field(
                    self.root.join(keys::INFO_PATH),
                    "data_path",
                    format!("cannot fill template {:?}", self.info.data_path),
                )
            })
    }

    /// File row of `ep`'s first frame within its data file.
    fn row_offset(&self, ep: &EpisodeMeta) -> usize {
        match self.version {
            Version::V3 => {
                ep.from_index
                    - self
                        .file_start
                        .get(&(ep.data_chunk, ep.data_file))
                        .copied()
                        .unwrap_or(ep.from_index)
            }
            Version::V2 => 0,
        }
    }

    fn open_cursor(&self, ep: &EpisodeMeta) -> Result<Cursor> {
        let path = self.data_file(ep)?;
        let builder = open_builder(&path)?;
        let total = builder.metadata().file_metadata().num_rows().max(0) as usize;
        let offset = self.row_offset(ep);
        if offset + ep.length > total {
            return Err(Error::format(
                &path,
                format!(
                    "episode {} needs rows {}..{} but the file has {total} rows",
                    ep.episode_index,
                    offset,
                    offset + ep.length
                ),
            ));
        }
        let mut wanted: Vec<&str> = vec![
            keys::TIMESTAMP,
            keys::FRAME_INDEX,
            keys::EPISODE_INDEX,
            keys::INDEX,
            keys::TASK_INDEX,
        ];
        wanted.extend(self.state.iter().map(|f| f.key.as_str()));
        wanted.extend(self.action.iter().map(|f| f.key.as_str()));
        wanted.extend(self.images.iter().map(|f| f.key.as_str()));
        let roots: Vec<usize> = builder
            .schema()
            .fields()
            .iter()
            .enumerate()
            .filter(|(_, f)| wanted.contains(&f.name().as_str()))
            .map(|(i, _)| i)
            .collect();
        let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
        // Row groups wholly before the episode are not opened at all.
        let mut before = 0;
        let mut first_group = 0;
        for g in builder.metadata().row_groups() {
            let rows = g.num_rows().max(0) as usize;
            if before + rows > offset {
                break;
            }
            before += rows;
            first_group += 1;
        }
        let groups: Vec<usize> = (first_group..builder.metadata().num_row_groups()).collect();
        let selection = RowSelection::from(vec![
            RowSelector::skip(offset - before),
            RowSelector::select(total - offset),
        ]);
        let reader = builder
            .with_projection(mask)
            .with_row_groups(groups)
            .with_row_selection(selection)
            .with_batch_size(1024)
            .build()
            .map_err(|source| Error::Parquet {
                path: path.clone(),
                source,
            })?;
        Ok(Cursor {
            path,
            key: (ep.data_chunk, ep.data_file, ep.episode_index),
            reader,
            pending: None,
            next_row: offset,
        })
    }

    /// Reads episode number `position` of the episode table (random access).
    pub fn read_episode(&self, position: usize) -> Result<Episode> {
        let ep = self.episodes.get(position).ok_or_else(|| {
            Error::format(
                &self.root,
                format!(
                    "episode position {position} out of range ({} episodes)",
                    self.episodes.len()
                ),
            )
        })?;
        let mut cursor = self.open_cursor(ep)?;
        // Poisoned or in use by another thread: decode with files of this call's own.
        let mut shared = self.video_cache.try_lock().ok();
        let mut own = VideoCache::default();
        let videos = shared.as_deref_mut().unwrap_or(&mut own);
        self.decode_episode(ep, &mut cursor, videos)
    }

    /// Consumes the dataset into a lazy episode stream (an [`EpisodeSource`]). Consecutive
    /// episodes of one data file are read from a single open reader.
    pub fn stream(self) -> EpisodeStream {
        EpisodeStream {
            ds: self,
            next: 0,
            cursor: None,
            videos: VideoCache::default(),
        }
    }

    fn decode_episode(
        &self,
        ep: &EpisodeMeta,
        cursor: &mut Cursor,
        videos: &mut VideoCache,
    ) -> Result<Episode> {
        let batches = cursor.take(ep.length)?;
        let path = cursor.path.clone();
        let path = path.as_path();
        let mut frames = Vec::with_capacity(ep.length);
        let mut task_index = None;
        for (row0, b) in &batches {
            let row0 = *row0;
            let n = b.num_rows();
            let ints = |k: &str| i64_column(column(b, path, k)?, path, k, row0);
            let ep_col = ints(keys::EPISODE_INDEX)?;
            let fi = ints(keys::FRAME_INDEX)?;
            let gi = ints(keys::INDEX)?;
            let ti = ints(keys::TASK_INDEX)?;
            let ts = f32_column(
                column(b, path, keys::TIMESTAMP)?,
                path,
                keys::TIMESTAMP,
                row0,
            )?;
            let vec_col = |f: &Option<FeatureSpec>| -> Result<Vec<Vec<f32>>> {
                match f {
                    Some(f) => f32_rows(column(b, path, &f.key)?, path, &f.key, f.shape[0], row0),
                    None => Ok(vec![Vec::new(); n]),
                }
            };
            let mut state = vec_col(&self.state)?.into_iter();
            let mut action = vec_col(&self.action)?.into_iter();
            let mut cams = Vec::with_capacity(self.images.len());
            for f in &self.images {
                let imgs = image_column(
                    column(b, path, &f.key)?,
                    path,
                    &f.key,
                    &f.shape,
                    &self.root,
                    row0,
                )?;
                cams.push((keys::camera_name(&f.key).to_string(), imgs.into_iter()));
            }
            for i in 0..n {
                let expect_global = (ep.from_index + frames.len()) as i64;
                if ep_col[i] != ep.episode_index as i64 || gi[i] != expect_global {
                    return Err(Error::field(
                        path,
                        keys::EPISODE_INDEX,
                        format!(
                            "row {}: episode_index {} / index {}, the episode table expects episode {} / index {expect_global}",
                            row0 + i,
                            ep_col[i],
                            gi[i],
                            ep.episode_index
                        ),
                    ));
                }
                task_index.get_or_insert(ti[i]);
                frames.push(Frame {
                    frame_index: usize::try_from(fi[i]).map_err(|_| {
                        Error::field(
                            path,
                            keys::FRAME_INDEX,
                            format!("row {}: negative", row0 + i),
                        )
                    })?,
                    timestamp: ts[i],
                    state: state.next().unwrap_or_default(),
                    action: action.next().unwrap_or_default(),
                    images: cams
                        .iter_mut()
                        .filter_map(|(k, it)| it.next().map(|img| (k.clone(), img)))
                        .collect(),
                });
            }
        }
        let mut requests = Vec::with_capacity(self.video_features.len());
        for f in &self.video_features {
            let file = self.video_file(&f.key, ep).ok_or_else(|| {
                Error::field(
                    self.root.join(keys::INFO_PATH),
                    "video_path",
                    format!("no video path template for video feature `{}`", f.key),
                )
            })?;
            requests.push(VideoRequest {
                key: &f.key,
                file,
                shape: &f.shape,
                window: ep
                    .videos
                    .get(&f.key)
                    .map(|v| (v.from_timestamp, v.to_timestamp)),
            });
        }
        if !requests.is_empty() {
            let decoded = videos.frames(&requests, &frames, self.options.tolerance_s)?;
            for (r, images) in requests.iter().zip(decoded) {
                let camera = keys::camera_name(r.key);
                for (frame, img) in frames.iter_mut().zip(images) {
                    frame.images.insert(camera.to_string(), img);
                }
            }
        }
        let task = match task_index.and_then(|t| usize::try_from(t).ok()) {
            Some(t) => self.tasks.get(&t).cloned().ok_or_else(|| {
                Error::field(
                    path,
                    keys::TASK_INDEX,
                    format!("task_index {t} is not in the task table"),
                )
            })?,
            None => Task {
                index: 0,
                instruction: ep.tasks.first().cloned().unwrap_or_default(),
                name: None,
            },
        };
        let episode = Episode {
            index: ep.episode_index,
            task,
            frames,
            success: ep.success,
            metadata: ep.metadata.clone(),
        };
        episode
            .validate()
            .map_err(|e| Error::format(path, e.to_string()))?;
        Ok(episode)
    }
}

/// An open data file positioned at some row.
struct Cursor {
    path: PathBuf,
    /// (chunk, file, episode) the cursor was opened for; v2.x files hold one episode.
    key: (usize, usize, usize),
    reader: ParquetRecordBatchReader,
    pending: Option<RecordBatch>,
    /// File row of the next row to hand out.
    next_row: usize,
}

impl Cursor {
    /// Takes the next `n` rows as batch slices tagged with their first file row.
    fn take(&mut self, mut n: usize) -> Result<Vec<(usize, RecordBatch)>> {
        let mut out = Vec::new();
        while n > 0 {
            let batch = match self.pending.take() {
                Some(b) => b,
                None => match self.reader.next() {
                    Some(b) => b.map_err(|source| Error::Arrow {
                        path: self.path.clone(),
                        source,
                    })?,
                    None => {
                        return Err(Error::format(
                            &self.path,
                            format!("file ended {n} rows before the episode table's end"),
                        ));
                    }
                },
            };
            let k = n.min(batch.num_rows());
            out.push((self.next_row, batch.slice(0, k)));
            if k < batch.num_rows() {
                self.pending = Some(batch.slice(k, batch.num_rows() - k));
            }
            self.next_row += k;
            n -= k;
        }
        Ok(out)
    }
}

/// A lazy stream of a dataset's episodes, in episode-table order.
pub struct EpisodeStream {
    ds: LeRobotDataset,
    next: usize,
    cursor: Option<Cursor>,
    /// Open video files, kept while consecutive episodes share them.
    videos: VideoCache,
}

impl EpisodeStream {
    /// The dataset being streamed.
    pub fn dataset(&self) -> &LeRobotDataset {
        &self.ds
    }

    fn next_episode(&mut self, position: usize) -> Result<Episode> {
        let ep = &self.ds.episodes[position];
        let reuse = match (&self.cursor, self.ds.version) {
            (Some(c), Version::V3) => {
                (c.key.0, c.key.1) == (ep.data_chunk, ep.data_file)
                    && c.next_row == self.ds.row_offset(ep)
            }
            _ => false,
        };
        if !reuse {
            self.cursor = Some(self.ds.open_cursor(ep)?);
        }
        match self.cursor.as_mut() {
            Some(c) => self.ds.decode_episode(ep, c, &mut self.videos),
            None => Err(Error::format(&self.ds.root, "no open data file")),
        }
    }
}

impl Iterator for EpisodeStream {
    type Item = stellar_data::Result<Episode>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.ds.episodes.len() {
            return None;
        }
        let position = self.next;
        self.next += 1;
        Some(
            self.next_episode(position)
                .map_err(|e| stellar_data::Error::Source(Box::new(e))),
        )
    }
}

impl EpisodeSource for EpisodeStream {
    fn spec(&self) -> &DatasetSpec {
        &self.ds.spec
    }
}
