//! A folder or file of HDF5 demonstrations as a lazy episode stream, whatever its layout.

use std::path::{Path, PathBuf};

use stellar_data::{DType, DatasetSpec, Episode, EpisodeSource, FeatureSpec, Task};

use crate::agibot::{self, AgibotEpisode, AgibotLayout, AgibotShape};
use crate::error::{Error, Result};
use crate::h5::H5;
use crate::robomimic::{self, DemoFile, DemoShape, RobomimicLayout};

/// Feature keys of the episodes produced: the names LeRobot datasets use, so the rest of the
/// pipeline treats an HDF5 dataset like any recorded one.
const STATE_KEY: &str = "observation.state";
const ACTION_KEY: &str = "action";
const IMAGES_PREFIX: &str = "observation.images.";

/// Which layout a path holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Hdf5Format {
    /// LIBERO's files: the robomimic layout with `data@problem_info` (the instruction).
    Libero,
    /// robomimic's files (no language: the instruction is the environment's name).
    Robomimic,
    /// An AgiBot World folder (`task_info/`, `proprio_stats/`).
    Agibot,
}

impl Hdf5Format {
    /// The format's name as the command line and reports spell it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Libero => "libero",
            Self::Robomimic => "robomimic",
            Self::Agibot => "agibot",
        }
    }
}

/// How to read each layout. The defaults read LIBERO's, robomimic's and AgiBot World's
/// (G1 with grippers) files as published.
#[derive(Clone, Debug, PartialEq)]
pub struct Hdf5Config {
    /// LIBERO's files.
    pub libero: RobomimicLayout,
    /// robomimic's files.
    pub robomimic: RobomimicLayout,
    /// AgiBot World folders.
    pub agibot: AgibotLayout,
}

impl Default for Hdf5Config {
    fn default() -> Self {
        Self {
            libero: RobomimicLayout::libero(),
            robomimic: RobomimicLayout::robomimic(),
            agibot: AgibotLayout::g1(),
        }
    }
}

impl Hdf5Config {
    /// The same configuration with every camera dropped (state-only episodes).
    pub fn without_cameras(mut self) -> Self {
        self.libero = self.libero.without_cameras();
        self.robomimic = self.robomimic.without_cameras();
        self.agibot = self.agibot.without_cameras();
        self
    }

    /// Checks every layout.
    pub fn validate(&self) -> Result<()> {
        self.libero.validate()?;
        self.robomimic.validate()?;
        self.agibot.validate()
    }
}

fn is_hdf5_name(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "hdf5" | "h5" | "he5"))
}

fn is_agibot_root(path: &Path) -> bool {
    path.join("task_info").is_dir() && path.join("proprio_stats").is_dir()
}

/// The HDF5 files directly in `dir` (`*.hdf5`, `*.h5`), sorted by name.
fn hdf5_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let io = |source| Error::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        if path.is_file() && is_hdf5_name(&path) {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

/// True when `path` is something [`Hdf5Source::open`] reads: an `.hdf5` / `.h5` file, a
/// folder of them, or an AgiBot World folder. Looks at names only.
pub fn is_hdf5_dataset(path: &Path) -> bool {
    if path.is_file() {
        return is_hdf5_name(path);
    }
    path.is_dir() && (is_agibot_root(path) || hdf5_files(path).is_ok_and(|f| !f.is_empty()))
}

/// Where the next episode comes from.
#[derive(Clone, Debug)]
enum Item {
    /// Demonstration `demo` of robomimic file `file`.
    Demo { file: usize, demo: usize },
    /// AgiBot World episode `0`.
    Agibot(usize),
}

/// What the source reads.
#[derive(Debug)]
enum Layout {
    Robomimic {
        layout: RobomimicLayout,
        files: Vec<DemoFile>,
        shape: DemoShape,
        /// The file open now (index into `files`).
        open: Option<(usize, H5)>,
    },
    Agibot {
        episodes: Vec<AgibotEpisode>,
        shape: AgibotShape,
    },
}

/// The episodes of a LIBERO / robomimic HDF5 file, a folder of them (one task per file, in
/// file-name order), or an AgiBot World folder (tasks by id, episodes by id), read one at a
/// time. The spec (state, action, cameras, every task, counts) is known once opened; every
/// episode is checked against it, and anything missing or of the wrong shape is an error
/// naming the file and the HDF5 path.
#[derive(Debug)]
pub struct Hdf5Source {
    root: PathBuf,
    format: Hdf5Format,
    layout: Layout,
    items: Vec<(Item, usize)>,
    next: usize,
    spec: DatasetSpec,
    warnings: Vec<String>,
}

impl Hdf5Source {
    /// Opens `path` (a file, a folder of files, or an AgiBot World folder) under `cfg`,
    /// reading every file's metadata and shapes but no frames.
    pub fn open(path: &Path, cfg: &Hdf5Config) -> Result<Self> {
        cfg.validate()?;
        if path.is_dir() && is_agibot_root(path) {
            return Self::open_agibot(path, &cfg.agibot);
        }
        let files = if path.is_dir() {
            let files = hdf5_files(path)?;
            if files.is_empty() {
                return Err(Error::Layout {
                    path: path.to_path_buf(),
                    message: "neither an AgiBot World folder (task_info/, proprio_stats/) nor a folder of .hdf5 / .h5 files".into(),
                });
            }
            files
        } else {
            vec![path.to_path_buf()]
        };
        Self::open_robomimic(path, files, cfg)
    }

    fn open_robomimic(root: &Path, paths: Vec<PathBuf>, cfg: &Hdf5Config) -> Result<Self> {
        let mut files = Vec::with_capacity(paths.len());
        let mut first: Option<(bool, DemoShape, PathBuf)> = None;
        for p in &paths {
            let h5 = H5::open(p)?;
            // The format decides the layout; probe with LIBERO's first.
            let libero = h5.attr_string_opt("data", "problem_info")?.is_some();
            let layout = if libero { &cfg.libero } else { &cfg.robomimic };
            let file = robomimic::inspect_open(&h5, layout)?;
            let shape = robomimic::probe(&h5, &file.demos[0], layout)?;
            match &first {
                None => first = Some((libero, shape, p.clone())),
                Some((l, s, f0)) => {
                    if *l != libero {
                        return Err(Error::Layout {
                            path: p.clone(),
                            message: format!(
                                "is {} but {} is {}: a folder holds one layout",
                                if libero { "LIBERO" } else { "robomimic" },
                                f0.display(),
                                if *l { "LIBERO" } else { "robomimic" }
                            ),
                        });
                    }
                    if s != &shape {
                        return Err(Error::Layout {
                            path: p.clone(),
                            message: format!(
                                "`data/{}` has action width {}, state {:?} and cameras {:?}; {} has {}, {:?} and {:?}",
                                file.demos[0],
                                shape.action,
                                shape.state,
                                shape
                                    .cameras
                                    .iter()
                                    .map(|(c, d)| (&c.key, d))
                                    .collect::<Vec<_>>(),
                                f0.display(),
                                s.action,
                                s.state,
                                s.cameras
                                    .iter()
                                    .map(|(c, d)| (&c.key, d))
                                    .collect::<Vec<_>>()
                            ),
                        });
                    }
                }
            }
            files.push(file);
        }
        let Some((libero, shape, _)) = first else {
            return Err(Error::Layout {
                path: root.to_path_buf(),
                message: "no HDF5 files".into(),
            });
        };
        let layout = if libero {
            cfg.libero.clone()
        } else {
            cfg.robomimic.clone()
        };
        let mut tasks: Vec<Task> = Vec::new();
        let mut items = Vec::new();
        for (f, file) in files.iter().enumerate() {
            // A file of one task names it; the tasks of a file of several have no name.
            let one = file.instructions.windows(2).all(|w| w[0] == w[1]);
            let name = one.then_some(file.name.as_str());
            for (d, instruction) in file.instructions.iter().enumerate() {
                let task = task_index(&mut tasks, instruction, name);
                items.push((Item::Demo { file: f, demo: d }, task));
            }
        }
        let fps = files[0].fps;
        if let Some(other) = files.iter().find(|f| f.fps != fps) {
            return Err(Error::Layout {
                path: other.path.clone(),
                message: format!(
                    "runs at {} frames per second, {} at {fps}",
                    other.fps,
                    files[0].path.display()
                ),
            });
        }
        let mut features = vec![
            vector(STATE_KEY, shape.state_names()),
            vector(ACTION_KEY, shape.action_names()),
        ];
        features.extend(shape.cameras.iter().map(|(c, dims)| FeatureSpec {
            key: format!("{IMAGES_PREFIX}{}", c.name),
            dtype: DType::Image,
            shape: dims.to_vec(),
            names: Some(vec!["height".into(), "width".into(), "channels".into()]),
        }));
        let mut warnings = Vec::new();
        let missing: Vec<&str> = layout
            .cameras
            .iter()
            .filter(|c| !shape.cameras.iter().any(|(k, _)| k.key == c.key))
            .map(|c| c.key.as_str())
            .collect();
        if !missing.is_empty() && !shape.cameras.is_empty() {
            warnings.push(format!(
                "{}: cameras {missing:?} are not in `data/{}/obs`; read without them",
                files[0].path.display(),
                files[0].demos[0]
            ));
        }
        let spec = DatasetSpec {
            fps,
            robot_type: Some(if libero {
                "panda".into()
            } else {
                "robosuite".into()
            }),
            features,
            tasks,
            num_episodes: items.len(),
            num_frames: files.iter().flat_map(|f| f.lengths.iter()).sum(),
        };
        Ok(Self {
            root: root.to_path_buf(),
            format: if libero {
                Hdf5Format::Libero
            } else {
                Hdf5Format::Robomimic
            },
            layout: Layout::Robomimic {
                layout,
                files,
                shape,
                open: None,
            },
            items,
            next: 0,
            spec,
            warnings,
        })
    }

    fn open_agibot(root: &Path, layout: &AgibotLayout) -> Result<Self> {
        let (episodes, mut warnings) = agibot::discover(root)?;
        let mut shape = agibot::probe(&episodes[0].path, layout)?;
        let mut tasks = Vec::new();
        let mut items = Vec::with_capacity(episodes.len());
        let mut num_frames = 0;
        for (i, ep) in episodes.iter().enumerate() {
            let name = format!("task_{}", ep.task_id);
            items.push((
                Item::Agibot(i),
                task_index(&mut tasks, &ep.instruction, Some(&name)),
            ));
            let h5 = H5::open(&ep.path)?;
            num_frames += h5.shape("timestamp")?.first().copied().unwrap_or(0);
        }
        // The cameras are those the first episode has; every other episode must have them.
        let (cameras, missing) = agibot::probe_cameras(&episodes[0], layout)?;
        if !missing.is_empty() {
            warnings.push(format!(
                "{}: no {} video; read without {}",
                episodes[0].videos.display(),
                missing
                    .iter()
                    .map(|m| format!("{m}.mp4"))
                    .collect::<Vec<_>>()
                    .join(", "),
                if missing.len() == 1 { "it" } else { "them" }
            ));
        }
        shape.cameras = cameras;
        let spec = DatasetSpec {
            fps: shape.fps,
            robot_type: Some("agibot_g1".into()),
            features: [
                vector(STATE_KEY, shape.state_names()),
                vector(ACTION_KEY, shape.action_names()),
            ]
            .into_iter()
            .chain(shape.cameras.iter().map(|c| FeatureSpec {
                key: format!("{IMAGES_PREFIX}{}", c.name),
                dtype: DType::Image,
                shape: c.dims.to_vec(),
                names: Some(vec!["height".into(), "width".into(), "channels".into()]),
            }))
            .collect(),
            tasks,
            num_episodes: items.len(),
            num_frames,
        };
        Ok(Self {
            root: root.to_path_buf(),
            format: Hdf5Format::Agibot,
            layout: Layout::Agibot { episodes, shape },
            items,
            next: 0,
            spec,
            warnings,
        })
    }

    /// The path opened.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The layout found.
    pub fn format(&self) -> Hdf5Format {
        self.format
    }

    /// Every file the source reads (the HDF5 files, and AgiBot World's `task_info/` lists and
    /// camera videos).
    pub fn files(&self) -> Vec<PathBuf> {
        match &self.layout {
            Layout::Robomimic { files, .. } => files.iter().map(|f| f.path.clone()).collect(),
            Layout::Agibot { episodes, shape } => {
                let mut tasks: Vec<PathBuf> = episodes
                    .iter()
                    .map(|e| {
                        self.root
                            .join("task_info")
                            .join(format!("task_{}.json", e.task_id))
                    })
                    .collect();
                tasks.dedup();
                tasks.extend(episodes.iter().map(|e| e.path.clone()));
                for e in episodes {
                    tasks.extend(
                        shape
                            .cameras
                            .iter()
                            .map(|c| e.videos.join(format!("{}.mp4", c.stem))),
                    );
                }
                tasks
            }
        }
    }

    /// What the reader left out and why (cameras absent or not decoded, listed episodes
    /// without their file).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Reads episode `position` (0-based, in stream order) without moving the stream.
    pub fn read_episode(&mut self, position: usize) -> Result<Episode> {
        let Some((item, task)) = self.items.get(position).cloned() else {
            return Err(Error::Layout {
                path: self.root.clone(),
                message: format!(
                    "episode {position} asked for; the dataset has {}",
                    self.items.len()
                ),
            });
        };
        let task = self.spec.tasks[task].clone();
        match (&mut self.layout, item) {
            (
                Layout::Robomimic {
                    layout,
                    files,
                    shape,
                    open,
                },
                Item::Demo { file, demo },
            ) => {
                if open.as_ref().is_none_or(|(f, _)| *f != file) {
                    *open = Some((file, H5::open(&files[file].path)?));
                }
                let Some((_, h5)) = open.as_ref() else {
                    unreachable!("opened above")
                };
                let f = &files[file];
                robomimic::read_demo(h5, f, &f.demos[demo], layout, shape, position, task)
            }
            (Layout::Agibot { episodes, shape }, Item::Agibot(i)) => {
                agibot::read_episode(&episodes[i], shape, position, task)
            }
            _ => unreachable!("items are made for their layout"),
        }
    }
}

/// The index in `tasks` of the task with `instruction` and `name`, added when new. Tasks are
/// told apart by name: two files of one instruction (LIBERO-90's scenes that share one) are
/// two tasks; tasks without a name (a file of several) by their instruction.
fn task_index(tasks: &mut Vec<Task>, instruction: &str, name: Option<&str>) -> usize {
    if let Some(i) = tasks
        .iter()
        .position(|t| t.instruction == instruction && t.name.as_deref() == name)
    {
        return i;
    }
    tasks.push(Task {
        index: tasks.len(),
        instruction: instruction.to_string(),
        name: name.map(str::to_string),
    });
    tasks.len() - 1
}

fn vector(key: &str, names: Vec<String>) -> FeatureSpec {
    FeatureSpec {
        key: key.to_string(),
        dtype: DType::Float32,
        shape: vec![names.len()],
        names: Some(names),
    }
}

impl Iterator for Hdf5Source {
    type Item = stellar_data::Result<Episode>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.items.len() {
            return None;
        }
        let position = self.next;
        self.next += 1;
        Some(
            self.read_episode(position)
                .map_err(|e| stellar_data::Error::Source(Box::new(e))),
        )
    }
}

impl EpisodeSource for Hdf5Source {
    fn spec(&self) -> &DatasetSpec {
        &self.spec
    }
}
