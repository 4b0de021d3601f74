//! AgiBot World's layout (recorded on AgiBot G1 robots): a dataset folder with
//! `task_info/task_<task id>.json` (a JSON list with one entry per episode: `episode_id`,
//! `task_name`, `init_scene_text`, `label_info.action_config` with the skill segments) and
//! `proprio_stats/<task id>/<episode id>/proprio_stats.h5`, whose datasets are
//! `timestamp (N,)` (int64 nanoseconds), `state/joint/position (N, 14)` (left arm then right
//! arm, rad), `state/effector/position (N, 2)` (grippers), `state/end/{position (N, 2, 3),
//! orientation (N, 2, 4)}`, `state/head/position`, `state/waist/position`, and under
//! `action/` the same fields, each with a sparse `index` of the frames at which the
//! controller sent a command. Fields a robot did not record are stored with shape `(0,)`.
//!
//! Cameras are MP4 files under `observations/<task id>/<episode id>/videos/`
//! (`head_color.mp4`, `hand_left_color.mp4`, `hand_right_color.mp4`), decoded by
//! `stellar-video`: each frame gets the video frame nearest its timestamp (within half a video
//! frame), as camera `observation.images.<head | hand_left | hand_right>`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;
use stellar_data::{Episode, Frame, Task};

use crate::error::{Error, Result};
use crate::h5::{H5, Rows};

/// The rate AgiBot World records at, used when an episode has fewer than two timestamps.
pub const AGIBOT_FPS: f32 = 30.0;

/// The G1's arm joints in the order of `state/joint/position` (left arm 1-7, then right arm
/// 1-7) and its two grippers of `*/effector/position` (left, right), named as the G1 sink's
/// embodiment in `stellar-robot` names them ([`stellar_data::g1`]).
pub use stellar_data::g1::{G1_ARM_JOINTS, G1_GRIPPERS};

/// Which datasets of `proprio_stats.h5` make the state and the action.
#[derive(Clone, Debug, PartialEq)]
pub struct AgibotLayout {
    /// Datasets concatenated, in order, into the state (each `(N, ...)`).
    pub state: Vec<String>,
    /// Datasets concatenated, in order, into the action: `(N, ...)`, or `(M, ...)` with a
    /// sibling `index (M,)` naming the frames commanded (each command then holds until the
    /// next; frames before the first take the first).
    pub action: Vec<String>,
    /// Frames per second, replacing the rate the timestamps show.
    pub fps: Option<f32>,
    /// Camera videos read, by file stem under `observations/<task>/<episode>/videos/`; a
    /// camera is named by its stem without `_color`. Those the first episode lacks are left out
    /// (with a warning); the others every episode must have.
    pub cameras: Vec<String>,
}

impl AgibotLayout {
    /// The G1 with grippers as AgiBot World's LeRobot conversion holds it: state and action
    /// are the 14 arm joint positions then the 2 gripper positions.
    pub fn g1() -> Self {
        Self {
            state: vec![
                "state/joint/position".into(),
                "state/effector/position".into(),
            ],
            action: vec![
                "action/joint/position".into(),
                "action/effector/position".into(),
            ],
            fps: None,
            cameras: vec![
                "head_color".into(),
                "hand_left_color".into(),
                "hand_right_color".into(),
            ],
        }
    }

    /// The same layout without cameras (state-only episodes).
    pub fn without_cameras(mut self) -> Self {
        self.cameras.clear();
        self
    }

    /// Checks the layout: a state and an action dataset at least, a positive rate.
    pub fn validate(&self) -> Result<()> {
        let bad = |message: &str| Error::Layout {
            path: PathBuf::from("AgiBot World layout"),
            message: message.to_string(),
        };
        if self.state.is_empty() || self.action.is_empty() {
            return Err(bad("state and action need at least one dataset each"));
        }
        if self.fps.is_some_and(|f| !(f.is_finite() && f > 0.0)) {
            return Err(bad("fps must be a positive rate"));
        }
        if let Some(c) =
            self.cameras.iter().enumerate().find_map(|(i, c)| {
                (c.trim().is_empty() || self.cameras[..i].contains(c)).then_some(c)
            })
        {
            return Err(bad(&format!("cameras: `{c}` empty or twice")));
        }
        Ok(())
    }

    /// Per-dimension names of `parts` (datasets with their widths): the G1's joint and
    /// gripper names for the default datasets, `<dataset>_<i>` otherwise.
    fn names(parts: &[(String, usize)]) -> Vec<String> {
        parts
            .iter()
            .flat_map(|(p, w)| {
                let known: Option<&[&str]> = if p.ends_with("joint/position") && *w == 14 {
                    Some(&G1_ARM_JOINTS)
                } else if p.ends_with("effector/position") && *w == 2 {
                    Some(&G1_GRIPPERS)
                } else {
                    None
                };
                match known {
                    Some(n) => n.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
                    None => (0..*w)
                        .map(|i| format!("{}_{i}", p.replace('/', ".")))
                        .collect(),
                }
            })
            .collect()
    }
}

/// One episode of an AgiBot World folder.
#[derive(Clone, Debug, PartialEq)]
pub struct AgibotEpisode {
    /// Task id (the `task_<id>.json` and `proprio_stats/<id>/` folder).
    pub task_id: u64,
    /// Episode id.
    pub episode_id: u64,
    /// Its `proprio_stats.h5`.
    pub path: PathBuf,
    /// Its camera videos' folder, `observations/<task>/<episode>/videos/`.
    pub videos: PathBuf,
    /// The instruction: the entry's `task_name`.
    pub instruction: String,
    /// The entry's `init_scene_text` and `label_info`, kept in the episode's metadata.
    pub info: BTreeMap<String, Value>,
}

/// The episodes of an AgiBot World folder, by task id then episode id, with warnings for
/// listed episodes whose `proprio_stats.h5` is absent (a partial download).
pub fn discover(root: &Path) -> Result<(Vec<AgibotEpisode>, Vec<String>)> {
    let task_dir = root.join("task_info");
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| Error::Io { path, source }
    };
    let mut tasks: Vec<(u64, PathBuf)> = Vec::new();
    for entry in std::fs::read_dir(&task_dir).map_err(io(&task_dir))? {
        let path = entry.map_err(io(&task_dir))?.path();
        let id = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_prefix("task_")?.strip_suffix(".json")?.parse().ok());
        if let Some(id) = id {
            tasks.push((id, path));
        }
    }
    tasks.sort();
    if tasks.is_empty() {
        return Err(Error::Layout {
            path: task_dir,
            message: "no task_<id>.json files".into(),
        });
    }
    let mut episodes = Vec::new();
    let mut warnings = Vec::new();
    for (task_id, json) in tasks {
        let text = std::fs::read_to_string(&json).map_err(io(&json))?;
        let sidecar = |message: String| Error::Sidecar {
            path: json.clone(),
            message,
        };
        let list: Value =
            serde_json::from_str(&text).map_err(|e| sidecar(format!("not JSON: {e}")))?;
        let Some(list) = list.as_array() else {
            return Err(sidecar("expected a list of episode entries".into()));
        };
        let mut mine = Vec::new();
        for (i, entry) in list.iter().enumerate() {
            let episode_id = entry
                .get("episode_id")
                .and_then(Value::as_u64)
                .ok_or_else(|| sidecar(format!("entry {i}: no integer `episode_id`")))?;
            let instruction = entry
                .get("task_name")
                .and_then(Value::as_str)
                .filter(|s| !s.trim().is_empty())
                .ok_or_else(|| {
                    sidecar(format!("entry {i} (episode {episode_id}): no `task_name`"))
                })?
                .to_string();
            let path = root
                .join("proprio_stats")
                .join(task_id.to_string())
                .join(episode_id.to_string())
                .join("proprio_stats.h5");
            if !path.is_file() {
                warnings.push(format!(
                    "{}: episode {episode_id} of task {task_id} is listed but {} is absent; skipped",
                    json.display(),
                    path.display()
                ));
                continue;
            }
            let mut info = BTreeMap::new();
            for key in ["init_scene_text", "label_info"] {
                if let Some(v) = entry.get(key) {
                    info.insert(key.to_string(), v.clone());
                }
            }
            let videos = root
                .join("observations")
                .join(task_id.to_string())
                .join(episode_id.to_string())
                .join("videos");
            mine.push(AgibotEpisode {
                task_id,
                episode_id,
                path,
                videos,
                instruction,
                info,
            });
        }
        mine.sort_by_key(|e| e.episode_id);
        episodes.extend(mine);
    }
    if episodes.is_empty() {
        return Err(Error::Layout {
            path: root.to_path_buf(),
            message: "no episode listed in task_info/ has its proprio_stats/<task>/<episode>/proprio_stats.h5".into(),
        });
    }
    Ok((episodes, warnings))
}

/// The state and action widths every episode must have, and the rate, from one file.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct AgibotShape {
    pub state: Vec<(String, usize)>,
    pub action: Vec<(String, usize)>,
    pub fps: f32,
    /// Every camera read.
    pub cameras: Vec<AgibotCamera>,
}

/// One camera of an AgiBot World episode.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct AgibotCamera {
    /// The video's file stem (`head_color`).
    pub stem: String,
    /// The camera's name (`head`).
    pub name: String,
    /// Frame size, height x width x 3.
    pub dims: [usize; 3],
}

impl AgibotShape {
    /// Per-dimension state names.
    pub fn state_names(&self) -> Vec<String> {
        AgibotLayout::names(&self.state)
    }

    /// Per-dimension action names.
    pub fn action_names(&self) -> Vec<String> {
        AgibotLayout::names(&self.action)
    }
}

fn width(h5: &H5, object: &str) -> Result<usize> {
    let shape = h5.shape(object)?;
    let w: usize = shape.iter().skip(1).product();
    if shape.len() < 2 || w == 0 {
        return Err(h5.shape_error(object, "(N, ...) with values per frame".into(), shape));
    }
    Ok(w)
}

/// The rate the timestamps (nanoseconds) show: one over the median step, to the nearest
/// frame per second.
fn rate(h5: &H5, stamps: &[i64]) -> Result<Option<f32>> {
    let mut steps: Vec<i64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    if steps.is_empty() {
        return Ok(None);
    }
    steps.sort_unstable();
    let median = steps[steps.len() / 2];
    if median <= 0 {
        return Err(h5.value_error(
            "timestamp",
            format!("the median step is {median} ns: timestamps must increase"),
        ));
    }
    Ok(Some((1e9 / median as f64).round().max(1.0) as f32))
}

/// The camera name of a video file stem (`head_color` -> `head`).
fn camera_name(stem: &str) -> String {
    stem.strip_suffix("_color").unwrap_or(stem).to_string()
}

/// The cameras of `layout` that `ep` has, with their frame sizes; the stems it lacks.
pub(crate) fn probe_cameras(
    ep: &AgibotEpisode,
    layout: &AgibotLayout,
) -> Result<(Vec<AgibotCamera>, Vec<String>)> {
    let mut found = Vec::new();
    let mut missing = Vec::new();
    for stem in &layout.cameras {
        let file = ep.videos.join(format!("{stem}.mp4"));
        if !file.is_file() {
            missing.push(stem.clone());
            continue;
        }
        let info = stellar_video::probe(&file)?;
        found.push(AgibotCamera {
            stem: stem.clone(),
            name: camera_name(stem),
            dims: [info.height, info.width, 3],
        });
    }
    Ok((found, missing))
}

/// The shape of the episodes, from `path` under `layout` (cameras are added by the caller).
pub(crate) fn probe(path: &Path, layout: &AgibotLayout) -> Result<AgibotShape> {
    let h5 = H5::open(path)?;
    let state = layout
        .state
        .iter()
        .map(|p| Ok((p.clone(), width(&h5, p)?)))
        .collect::<Result<Vec<_>>>()?;
    let action = layout
        .action
        .iter()
        .map(|p| Ok((p.clone(), width(&h5, p)?)))
        .collect::<Result<Vec<_>>>()?;
    let fps = match layout.fps {
        Some(f) => f,
        None => rate(&h5, &h5.read_i64("timestamp")?)?.unwrap_or(AGIBOT_FPS),
    };
    Ok(AgibotShape {
        state,
        action,
        fps,
        cameras: Vec::new(),
    })
}

/// An action dataset at `object` made dense over `n` frames: as stored when it has `n` rows,
/// else spread over the frames its sibling `index` names, each command held until the next.
fn dense_action(h5: &H5, object: &str, n: usize, w: usize) -> Result<Rows> {
    let index_path = match object.rsplit_once('/') {
        Some((parent, _)) => format!("{parent}/index"),
        None => "index".to_string(),
    };
    let index = if h5.exists(&index_path) {
        let index = h5.read_i64(&index_path)?;
        if let Some(bad) = index.iter().find(|&&i| i < 0 || i as usize >= n) {
            return Err(h5.value_error(
                &index_path,
                format!("frame index {bad} outside the episode's {n} frames"),
            ));
        }
        Some(index)
    } else {
        None
    };
    let shape = h5.shape(object)?;
    let rows = shape.first().copied().unwrap_or(0);
    if rows == n {
        return h5.read_rows(object, Some(n), Some(w));
    }
    let Some(index) = index.filter(|i| i.len() == rows && rows > 0) else {
        return Err(h5.shape_error(
            object,
            format!("({n}, ...) like `timestamp`, or as many rows as `{index_path}`"),
            shape,
        ));
    };
    if index.windows(2).any(|p| p[1] <= p[0]) {
        return Err(h5.value_error(&index_path, "frame indices must increase"));
    }
    let sparse = h5.read_rows(object, Some(rows), Some(w))?;
    let mut data = Vec::with_capacity(n * w);
    let mut k = 0;
    for frame in 0..n {
        while k + 1 < rows && index[k + 1] as usize <= frame {
            k += 1;
        }
        data.extend_from_slice(sparse.row(k));
    }
    Ok(Rows {
        rows: n,
        width: w,
        data,
    })
}

/// Reads `ep` as episode `index` of `task`, checking its datasets against `shape`.
pub(crate) fn read_episode(
    ep: &AgibotEpisode,
    shape: &AgibotShape,
    index: usize,
    task: Task,
) -> Result<Episode> {
    let h5 = H5::open(&ep.path)?;
    let stamps = h5.read_i64("timestamp")?;
    let n = stamps.len();
    if n == 0 {
        return Err(h5.shape_error("timestamp", "(N,) with N > 0".into(), vec![0]));
    }
    let state = shape
        .state
        .iter()
        .map(|(p, w)| h5.read_rows(p, Some(n), Some(*w)))
        .collect::<Result<Vec<_>>>()?;
    let action = shape
        .action
        .iter()
        .map(|(p, w)| dense_action(&h5, p, n, *w))
        .collect::<Result<Vec<_>>>()?;
    let t0 = stamps[0];
    let times: Vec<f64> = stamps.iter().map(|s| (s - t0) as f64 / 1e9).collect();
    let mut cameras: Vec<(String, std::vec::IntoIter<stellar_data::Image>)> = Vec::new();
    for AgibotCamera { stem, name, dims } in &shape.cameras {
        let file = ep.videos.join(format!("{stem}.mp4"));
        let mut video = stellar_video::VideoReader::open(&file)?;
        let video_fps = video.info().fps;
        let rate = if video_fps > 0.0 {
            video_fps
        } else {
            f64::from(shape.fps)
        };
        // The frame nearest each timestamp, at most half a video frame away (plus 1 ms for
        // the recorder's jitter).
        let images = video.frames_at(&times, 0.5 / rate + 1e-3)?;
        if let Some(img) = images.iter().find(|i| i.shape() != *dims) {
            return Err(Error::Layout {
                path: file,
                message: format!(
                    "frames are {:?}, the first episode's `{stem}` is {dims:?}",
                    img.shape()
                ),
            });
        }
        cameras.push((name.clone(), images.into_iter()));
    }
    let mut frames = Vec::with_capacity(n);
    for (i, stamp) in stamps.iter().enumerate() {
        let mut images = BTreeMap::new();
        for (key, rest) in &mut cameras {
            if let Some(img) = rest.next() {
                images.insert(key.clone(), img);
            }
        }
        frames.push(Frame {
            frame_index: i,
            timestamp: ((stamp - t0) as f64 / 1e9) as f32,
            state: state
                .iter()
                .flat_map(|r| r.row(i).iter().copied())
                .collect(),
            action: action
                .iter()
                .flat_map(|r| r.row(i).iter().copied())
                .collect(),
            images,
        });
    }
    let mut metadata = ep.info.clone();
    metadata.insert("task_id".into(), Value::from(ep.task_id));
    metadata.insert("episode_id".into(), Value::from(ep.episode_id));
    metadata.insert("source".into(), Value::from(ep.path.display().to_string()));
    let episode = Episode {
        index,
        task,
        frames,
        success: None,
        metadata,
    };
    episode
        .validate()
        .map_err(|e| h5.value_error("timestamp", e.to_string()))?;
    Ok(episode)
}
