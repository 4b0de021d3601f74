//! A fleet of recordings as a lazy episode stream.

use std::path::{Path, PathBuf};

use stellar_data::{DType, DatasetSpec, Episode, EpisodeSource, FeatureSpec, Task};

use crate::error::{Error, Result};
use crate::layout::RecordingLayout;
use crate::reader::{Recording, read_recording};

/// Feature keys of the episodes produced, the same names LeRobot datasets use so that the
/// rest of the pipeline treats a fleet like any recorded dataset.
const STATE_KEY: &str = "observation.state";
const ACTION_KEY: &str = "action";
/// Prefix of camera feature keys (`observation.images.<camera name>`).
const IMAGES_PREFIX: &str = "observation.images.";

/// Streams the episodes of a list of MCAP recordings, one file per episode, in order.
/// Tasks are numbered by first appearance of their instruction; the spec's task table grows as
/// episodes are read. Every recording must have the state / action joints and the camera
/// image sizes of the first.
#[derive(Debug)]
pub struct McapSource {
    files: Vec<PathBuf>,
    next: usize,
    layout: RecordingLayout,
    spec: DatasetSpec,
    first: Option<Recording>,
}

impl McapSource {
    /// Opens `files` (read in the given order). Reads the first recording to learn the state
    /// and action layout; later ones are read lazily.
    pub fn open(files: Vec<PathBuf>, layout: RecordingLayout) -> Result<Self> {
        layout.validate()?;
        let Some(first_path) = files.first() else {
            return Err(Error::Layout {
                field: "files",
                message: "no recordings given".into(),
            });
        };
        let first = read_recording(first_path, &layout)?;
        let feature = |key: &str, names: &[String]| FeatureSpec {
            key: key.to_string(),
            dtype: DType::Float32,
            shape: vec![names.len()],
            names: Some(names.to_vec()),
        };
        let mut features = vec![
            feature(STATE_KEY, &first.state_names),
            feature(ACTION_KEY, &first.action_names),
        ];
        features.extend(
            camera_shapes(&first, &layout)
                .into_iter()
                .map(|(name, shape)| FeatureSpec {
                    key: format!("{IMAGES_PREFIX}{name}"),
                    dtype: DType::Image,
                    shape: shape.to_vec(),
                    names: Some(vec!["height".into(), "width".into(), "channels".into()]),
                }),
        );
        let spec = DatasetSpec {
            fps: layout.rate_hz as f32,
            robot_type: None,
            features,
            tasks: Vec::new(),
            num_episodes: files.len(),
            num_frames: first.frames.len(),
        };
        Ok(Self {
            files,
            next: 0,
            layout,
            spec,
            first: Some(first),
        })
    }

    /// Opens every `*.mcap` file directly in `dir`, sorted by file name.
    pub fn open_dir(dir: &Path, layout: RecordingLayout) -> Result<Self> {
        let io = |source| Error::Io {
            path: dir.to_path_buf(),
            source,
        };
        let mut files = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(io)? {
            let path = entry.map_err(io)?.path();
            if path.extension().is_some_and(|e| e == "mcap") && path.is_file() {
                files.push(path);
            }
        }
        files.sort();
        if files.is_empty() {
            return Err(Error::Recording {
                path: dir.to_path_buf(),
                message: "no .mcap files in this directory".into(),
            });
        }
        Self::open(files, layout)
    }

    fn task_for(&mut self, instruction: &str) -> Task {
        if let Some(t) = self
            .spec
            .tasks
            .iter()
            .find(|t| t.instruction == instruction)
        {
            return t.clone();
        }
        let task = Task {
            index: self.spec.tasks.len(),
            instruction: instruction.to_string(),
            name: None,
        };
        self.spec.tasks.push(task.clone());
        task
    }

    fn read_next(&mut self, index: usize) -> Result<Episode> {
        let path = self.files[index].clone();
        let recording = match self.first.take() {
            Some(r) => r,
            None => read_recording(&path, &self.layout)?,
        };
        for (key, names) in [
            (STATE_KEY, &recording.state_names),
            (ACTION_KEY, &recording.action_names),
        ] {
            let expected = self.spec.feature(key).and_then(|f| f.names.as_ref());
            if expected != Some(names) {
                return Err(Error::Recording {
                    path: path.clone(),
                    message: format!(
                        "{key} joints {names:?} differ from the first recording's {expected:?}"
                    ),
                });
            }
        }
        for (name, shape) in camera_shapes(&recording, &self.layout) {
            let key = format!("{IMAGES_PREFIX}{name}");
            let expected = self.spec.feature(&key).map(|f| f.shape.as_slice());
            if expected != Some(&shape[..]) {
                return Err(Error::Recording {
                    path: path.clone(),
                    message: format!(
                        "{key} images are {shape:?}, the first recording's are {expected:?}"
                    ),
                });
            }
        }
        if index > 0 {
            self.spec.num_frames += recording.frames.len();
        }
        let task = self.task_for(&recording.instruction);
        let episode = recording.into_episode(index, task);
        episode.validate().map_err(|e| Error::Recording {
            path,
            message: e.to_string(),
        })?;
        Ok(episode)
    }
}

/// Every camera of a recording, in the layout's order, with its image shape (`[height, width,
/// channels]`) from the first frame (the reader gives every frame the layout's cameras, each
/// at one size).
fn camera_shapes(recording: &Recording, layout: &RecordingLayout) -> Vec<(String, [usize; 3])> {
    let Some(frame) = recording.frames.first() else {
        return Vec::new();
    };
    layout
        .cameras
        .iter()
        .filter_map(|c| {
            frame
                .images
                .get(&c.name)
                .map(|im| (c.name.clone(), im.shape()))
        })
        .collect()
}

impl Iterator for McapSource {
    type Item = stellar_data::Result<Episode>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.files.len() {
            return None;
        }
        let index = self.next;
        self.next += 1;
        Some(
            self.read_next(index)
                .map_err(|e| stellar_data::Error::Source(Box::new(e))),
        )
    }
}

impl EpisodeSource for McapSource {
    fn spec(&self) -> &DatasetSpec {
        &self.spec
    }
}
