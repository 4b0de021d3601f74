//! The robomimic / LIBERO layout: one HDF5 file per task, its demonstrations under
//! `data/demo_N/` (`actions (T, A)`, `obs/<key> (T, ...)`, `states (T, S)`, `rewards (T,)`,
//! `dones (T,)`, attribute `num_samples`), the environment in the `data` group's `env_args`
//! attribute (JSON: `env_name`, `env_kwargs.control_freq`, ...).
//!
//! LIBERO's files (written by LIBERO's `scripts/create_dataset.py`) add the `data` attributes
//! `problem_info` (JSON with `problem_name`, `domain_name` and the task's
//! `language_instruction`), `env_name`, `bddl_file_name`, `macros_image_convention`, `tag`,
//! `num_demos` and `total`; their `obs/` holds `agentview_rgb` and `eye_in_hand_rgb`
//! (`(T, 128, 128, 3)` uint8), `joint_states (T, 7)`, `gripper_states (T, 2)`,
//! `ee_states (T, 6)` (position and axis-angle), `ee_pos`, `ee_ori`.
//!
//! The instruction of a demonstration is its own `language_instruction` attribute when it
//! has one (a file of several tasks), else the file's (`problem_info`, or a
//! `data@language_instruction` attribute), else the environment's name.
//!
//! A file's task is named by what identifies it best: for LIBERO, its BDDL file
//! (`data@bddl_file_name`, else `env_args.bddl_file`), `<suite>/<stem>` when the BDDL file
//! lies in a folder named after one of LIBERO's suites, else its stem; without one, the
//! file's own stem less `_demo`. For robomimic, the environment's name, else the file stem.
//!
//! [`RobomimicLayout`] says which `obs/` datasets make the state and which are cameras;
//! [`RobomimicLayout::libero`] names the state and cameras as LeRobot's LIBERO datasets do
//! (`observation.state` = end-effector position, axis-angle and gripper: 8 values;
//! cameras `image` and `wrist_image`, turned upright).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;
use stellar_data::{Episode, Frame, Image, Task};

use crate::error::{Error, Result};
use crate::h5::H5;

/// LIBERO's benchmark suites, the folders of its BDDL files that name a task's suite.
pub const LIBERO_SUITES: [&str; 5] = [
    "libero_10",
    "libero_goal",
    "libero_spatial",
    "libero_object",
    "libero_90",
];

/// The task name a LIBERO BDDL path gives (`.../libero_goal/open_the_middle_drawer_of_the_cabinet.bddl`
/// -> `libero_goal/open_the_middle_drawer_of_the_cabinet`): `<suite>/<stem>` when the file's
/// folder is one of [`LIBERO_SUITES`], else the stem. None for a path without a stem.
/// Either `/` or `\` separates folders (the files were written on several systems).
pub fn libero_name_from_bddl(path: &str) -> Option<String> {
    let parts: Vec<&str> = path.split(['/', '\\']).filter(|p| !p.is_empty()).collect();
    let file = parts.last()?;
    let stem = file.strip_suffix(".bddl").unwrap_or(file).trim();
    if stem.is_empty() {
        return None;
    }
    Some(match parts.len().checked_sub(2).map(|i| parts[i]) {
        Some(suite) if LIBERO_SUITES.contains(&suite) => format!("{suite}/{stem}"),
        _ => stem.to_string(),
    })
}

/// robosuite's control rate when a file does not state one (`env_kwargs.control_freq`).
pub const ROBOSUITE_CONTROL_FREQ: f32 = 20.0;

/// One camera: the `obs/` dataset and the camera name it becomes
/// (`observation.images.<name>`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraKey {
    /// Dataset name under `obs/` (`agentview_rgb`).
    pub key: String,
    /// Camera name in Stellar (`image`).
    pub name: String,
}

impl CameraKey {
    /// `obs/<key>` read as camera `name`.
    pub fn new(key: impl Into<String>, name: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            name: name.into(),
        }
    }
}

/// What of a robomimic / LIBERO demonstration becomes an [`Episode`].
#[derive(Clone, Debug, PartialEq)]
pub struct RobomimicLayout {
    /// `obs/` datasets concatenated, in order, into the state (each `(T, d)`).
    pub state_keys: Vec<String>,
    /// Cameras, read when the file has them (a file without any is read state-only; once the
    /// first demonstration has a camera, every demonstration must).
    pub cameras: Vec<CameraKey>,
    /// Turn every image by 180 degrees (LIBERO renders upside down, OpenGL's convention;
    /// LeRobot's LIBERO datasets hold the images turned upright).
    pub rotate_180: bool,
    /// The instruction of every file's task, replacing what the file says (robomimic files
    /// carry no language, only the environment's name).
    pub instruction: Option<String>,
    /// Frames per second, replacing `env_args.env_kwargs.control_freq`.
    pub fps: Option<f32>,
    /// Read only the demonstrations a robomimic filter key lists (`mask/<key>`: `train`,
    /// `valid`, `20_percent`, ...).
    pub filter_key: Option<String>,
}

impl RobomimicLayout {
    /// LIBERO's files as LeRobot's LIBERO datasets hold them: state `obs/ee_states` (end
    /// effector position and axis-angle, 6) then `obs/gripper_states` (2); cameras
    /// `agentview_rgb` as `image` and `eye_in_hand_rgb` as `wrist_image`, turned upright.
    pub fn libero() -> Self {
        Self {
            state_keys: vec!["ee_states".into(), "gripper_states".into()],
            cameras: vec![
                CameraKey::new("agentview_rgb", "image"),
                CameraKey::new("eye_in_hand_rgb", "wrist_image"),
            ],
            rotate_180: true,
            instruction: None,
            fps: None,
            filter_key: None,
        }
    }

    /// robomimic's datasets (`image.hdf5` / `low_dim.hdf5` of Lift, Can, Square, ...):
    /// state `robot0_eef_pos` (3), `robot0_eef_quat` (4), `robot0_gripper_qpos` (2), robomimic's
    /// proprioception; cameras `agentview_image` and `robot0_eye_in_hand_image` under their
    /// own names, as stored.
    pub fn robomimic() -> Self {
        Self {
            state_keys: vec![
                "robot0_eef_pos".into(),
                "robot0_eef_quat".into(),
                "robot0_gripper_qpos".into(),
            ],
            cameras: vec![
                CameraKey::new("agentview_image", "agentview"),
                CameraKey::new("robot0_eye_in_hand_image", "robot0_eye_in_hand"),
            ],
            rotate_180: false,
            instruction: None,
            fps: None,
            filter_key: None,
        }
    }

    /// The same layout without cameras (a state-only dataset).
    pub fn without_cameras(mut self) -> Self {
        self.cameras.clear();
        self
    }

    /// Checks the layout: at least one state key, no name twice, a positive rate.
    pub fn validate(&self) -> Result<()> {
        let bad = |message: String| Error::Layout {
            path: PathBuf::from("robomimic layout"),
            message,
        };
        if self.state_keys.is_empty() {
            return Err(bad("state_keys: at least one obs/ dataset is needed".into()));
        }
        let mut seen = std::collections::BTreeSet::new();
        for k in &self.state_keys {
            if !seen.insert(k) {
                return Err(bad(format!("state_keys: `{k}` is listed twice")));
            }
        }
        let mut names = std::collections::BTreeSet::new();
        for c in &self.cameras {
            if c.name.is_empty() || !names.insert(&c.name) {
                return Err(bad(format!("cameras: name `{}` empty or twice", c.name)));
            }
        }
        if let Some(fps) = self.fps
            && !(fps.is_finite() && fps > 0.0)
        {
            return Err(bad(format!("fps: {fps} is not a positive rate")));
        }
        Ok(())
    }
}

/// What one file holds, read from its `data` group without reading any demonstration.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoFile {
    /// The file.
    pub path: PathBuf,
    /// The demonstration groups (`demo_0`, `demo_1`, ...), in numeric order.
    pub demos: Vec<String>,
    /// Frames in each demonstration (the first dimension of its `actions`).
    pub lengths: Vec<usize>,
    /// Each demonstration's instruction, in `demos` order.
    pub instructions: Vec<String>,
    /// The task's name: for LIBERO the BDDL file's (`<suite>/<stem>`, see
    /// [`libero_name_from_bddl`]), else the file name without `_demo`; for robomimic the
    /// environment's name, else the file stem.
    pub name: String,
    /// Frames per second.
    pub fps: f32,
    /// True for LIBERO's files (the `data` group has `problem_info`).
    pub libero: bool,
    /// Provenance kept in each episode's metadata (environment name, BDDL file, ...).
    pub provenance: BTreeMap<String, Value>,
}

/// The widths every demonstration must have: action, each state key, each camera present.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct DemoShape {
    pub action: usize,
    pub state: Vec<(String, usize)>,
    pub cameras: Vec<(CameraKey, [usize; 3])>,
}

impl DemoShape {
    /// Width of the concatenated state.
    pub fn state_width(&self) -> usize {
        self.state.iter().map(|(_, w)| w).sum()
    }

    /// Per-dimension names of the state: `<key>_<i>`.
    pub fn state_names(&self) -> Vec<String> {
        self.state
            .iter()
            .flat_map(|(k, w)| (0..*w).map(move |i| format!("{k}_{i}")))
            .collect()
    }

    /// Per-dimension names of the action: `actions_<i>`.
    pub fn action_names(&self) -> Vec<String> {
        (0..self.action).map(|i| format!("actions_{i}")).collect()
    }
}

/// The demonstration groups of `data`, sorted by their number (`demo_2` before `demo_10`).
fn demo_groups(h5: &H5) -> Result<Vec<String>> {
    let mut demos: Vec<(u64, String)> = h5
        .members("data")?
        .into_iter()
        .filter_map(|m| {
            let n = m.strip_prefix("demo_")?.parse::<u64>().ok()?;
            Some((n, m))
        })
        .collect();
    demos.sort();
    if demos.is_empty() {
        return Err(Error::Missing {
            path: h5.path().to_path_buf(),
            object: "data/demo_0".into(),
            present: h5.members("data").unwrap_or_default(),
        });
    }
    Ok(demos.into_iter().map(|(_, m)| m).collect())
}

/// The JSON attribute `name` of `data`, when present.
fn json_attr(h5: &H5, name: &str) -> Result<Option<Value>> {
    let Some(text) = h5.attr_string_opt("data", name)? else {
        return Ok(None);
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| h5.value_error(&format!("data@{name}"), format!("not JSON: {e}")))
}

/// Reads what `path` holds (its `data` group's attributes, its demonstrations' names and
/// lengths) under `layout`.
pub fn inspect(path: &Path, layout: &RobomimicLayout) -> Result<DemoFile> {
    let h5 = H5::open(path)?;
    inspect_open(&h5, layout)
}

pub(crate) fn inspect_open(h5: &H5, layout: &RobomimicLayout) -> Result<DemoFile> {
    h5.group("data")?;
    let mut demos = demo_groups(h5)?;
    if let Some(key) = &layout.filter_key {
        let listed = h5.read_strings(&format!("mask/{key}"))?;
        for name in &listed {
            if !demos.contains(name) {
                return Err(h5.value_error(
                    &format!("mask/{key}"),
                    format!("lists `{name}`, which is not a group of `data`"),
                ));
            }
        }
        demos.retain(|d| listed.contains(d));
        if demos.is_empty() {
            return Err(h5.value_error(&format!("mask/{key}"), "lists no demonstrations"));
        }
    }
    let problem_info = json_attr(h5, "problem_info")?;
    let env_args = json_attr(h5, "env_args")?;
    let env_name = match h5.attr_string_opt("data", "env_name")? {
        Some(n) => Some(n),
        None => env_args
            .as_ref()
            .and_then(|a| a.get("env_name"))
            .and_then(Value::as_str)
            .map(str::to_string),
    };
    let env_name = match env_name {
        Some(n) => Some(n),
        // robomimic's raw demonstrations name the environment in `data@env`.
        None => h5.attr_string_opt("data", "env")?,
    };
    let libero = problem_info.is_some();
    // The file's language: LIBERO's `problem_info`, else a `language_instruction` attribute.
    let file_language = match &problem_info {
        Some(info) => Some(
            info.get("language_instruction")
                .and_then(Value::as_str)
                .map(str::to_string)
                .ok_or_else(|| {
                    h5.value_error(
                        "data@problem_info",
                        "has no string `language_instruction` (LIBERO writes the task's instruction there)",
                    )
                })?,
        ),
        None => h5.attr_string_opt("data", "language_instruction")?,
    };
    // Each demonstration's: its own attribute first (files of several tasks), then the file's,
    // then the environment's name.
    let mut instructions = Vec::with_capacity(demos.len());
    for d in &demos {
        let group = format!("data/{d}");
        let own = h5.attr_string_opt(&group, "language_instruction")?;
        let (text, from) = match (&layout.instruction, own, &file_language, &env_name) {
            (Some(i), ..) => (i.clone(), "the layout's instruction".to_string()),
            (None, Some(own), ..) => (own, format!("{group}@language_instruction")),
            (None, None, Some(f), _) => (f.clone(), "data@problem_info".to_string()),
            (None, None, None, Some(env)) => (env.clone(), "data@env_args".to_string()),
            (None, None, None, None) => {
                return Err(h5.value_error(
                    "data",
                    format!(
                        "no language: none of `{group}@language_instruction`, `data@problem_info` (LIBERO), \
                         `data@language_instruction`, or an environment name in `data@env_args`; \
                         give the instruction (`stellar import --instruction`)"
                    ),
                ));
            }
        };
        if text.trim().is_empty() {
            return Err(h5.value_error(&from, "the language instruction is empty"));
        }
        instructions.push(text);
    }
    let stem = h5
        .path()
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let bddl = match h5.attr_string_opt("data", "bddl_file_name")? {
        Some(b) => Some(b),
        None => env_args
            .as_ref()
            .and_then(|a| a.get("bddl_file"))
            .and_then(Value::as_str)
            .map(str::to_string),
    };
    let name = if libero {
        bddl.as_deref()
            .and_then(libero_name_from_bddl)
            .unwrap_or_else(|| stem.strip_suffix("_demo").unwrap_or(&stem).to_string())
    } else {
        env_name.clone().unwrap_or(stem)
    };
    let control_freq = env_args
        .as_ref()
        .and_then(|a| a.pointer("/env_kwargs/control_freq"))
        .and_then(Value::as_f64);
    let fps = match (layout.fps, control_freq) {
        (Some(f), _) => f,
        (None, Some(f)) if f.is_finite() && f > 0.0 => f as f32,
        (None, Some(f)) => {
            return Err(h5.value_error(
                "data@env_args",
                format!("env_kwargs.control_freq {f} is not a positive rate"),
            ));
        }
        (None, None) => ROBOSUITE_CONTROL_FREQ,
    };
    let mut lengths = Vec::with_capacity(demos.len());
    for d in &demos {
        let object = format!("data/{d}/actions");
        let shape = h5.shape(&object)?;
        match shape.as_slice() {
            [t, a] if *t > 0 && *a > 0 => lengths.push(*t),
            _ => {
                return Err(h5.shape_error(&object, "(T, action width), T > 0".into(), shape));
            }
        }
    }
    let mut provenance = BTreeMap::new();
    if let Some(env) = &env_name {
        provenance.insert("env_name".into(), Value::from(env.clone()));
    }
    for key in ["bddl_file_name", "tag", "macros_image_convention"] {
        if let Some(v) = h5.attr_string_opt("data", key)? {
            provenance.insert(key.into(), Value::from(v));
        }
    }
    if let Some(info) = problem_info {
        provenance.insert("problem_info".into(), info);
    }
    Ok(DemoFile {
        path: h5.path().to_path_buf(),
        demos,
        lengths,
        instructions,
        name,
        fps,
        libero,
        provenance,
    })
}

/// The shape every demonstration must have, from `demo` of `h5`: the action width, each
/// state key's width and the cameras of the layout that it has.
pub(crate) fn probe(h5: &H5, demo: &str, layout: &RobomimicLayout) -> Result<DemoShape> {
    let base = format!("data/{demo}");
    let action = match h5.shape(&format!("{base}/actions"))?.as_slice() {
        [_, a] => *a,
        other => {
            return Err(h5.shape_error(
                &format!("{base}/actions"),
                "(T, action width)".into(),
                other.to_vec(),
            ));
        }
    };
    let mut state = Vec::new();
    for key in &layout.state_keys {
        let object = format!("{base}/obs/{key}");
        let shape = h5.shape(&object)?;
        let w: usize = shape.iter().skip(1).product();
        if shape.len() < 2 || w == 0 {
            return Err(h5.shape_error(&object, "(T, d) low-dimensional values".into(), shape));
        }
        state.push((key.clone(), w));
    }
    let mut cameras = Vec::new();
    for cam in &layout.cameras {
        let object = format!("{base}/obs/{}", cam.key);
        if h5.exists(&object) {
            let shape = h5.shape(&object)?;
            cameras.push((cam.clone(), h5.image_shape(&object, &shape, None)?));
        }
    }
    Ok(DemoShape {
        action,
        state,
        cameras,
    })
}

/// Reads demonstration `demo` of `file` as episode `index` of `task`, checking every dataset
/// of the layout against `shape`.
pub(crate) fn read_demo(
    h5: &H5,
    file: &DemoFile,
    demo: &str,
    layout: &RobomimicLayout,
    shape: &DemoShape,
    index: usize,
    task: Task,
) -> Result<Episode> {
    let base = format!("data/{demo}");
    let actions = h5.read_rows(&format!("{base}/actions"), None, Some(shape.action))?;
    let t = actions.rows;
    if t == 0 {
        return Err(h5.shape_error(
            &format!("{base}/actions"),
            "(T, action width), T > 0".into(),
            vec![0, shape.action],
        ));
    }
    // The layout's other per-step datasets: present, T rows.
    let states = format!("{base}/states");
    let s = h5.shape(&states)?;
    if s.len() != 2 || s[0] != t {
        return Err(h5.shape_error(&states, format!("({t}, simulator state width)"), s));
    }
    let rewards = h5.read_rows(&format!("{base}/rewards"), Some(t), Some(1))?;
    let dones = h5.read_rows(&format!("{base}/dones"), Some(t), Some(1))?;
    if let Some(n) = h5.attr_f64_opt(&base, "num_samples")?
        && n != t as f64
    {
        return Err(h5.value_error(
            &format!("{base}@num_samples"),
            format!("says {n} samples, `actions` has {t} rows"),
        ));
    }
    let mut parts = Vec::with_capacity(shape.state.len());
    for (key, w) in &shape.state {
        parts.push(h5.read_rows(&format!("{base}/obs/{key}"), Some(t), Some(*w))?);
    }
    let mut cameras = Vec::with_capacity(shape.cameras.len());
    for (cam, dims) in &shape.cameras {
        let object = format!("{base}/obs/{}", cam.key);
        let (have, frames) = h5.read_image_frames(&object, t, layout.rotate_180)?;
        if have != *dims {
            let mut actual = vec![t];
            actual.extend(have);
            return Err(h5.shape_error(
                &object,
                format!(
                    "({t}, {}, {}, 3) like the first demonstration's",
                    dims[0], dims[1]
                ),
                actual,
            ));
        }
        cameras.push((cam, have, frames.into_iter()));
    }
    let mut frames = Vec::with_capacity(t);
    for i in 0..t {
        let mut state = Vec::with_capacity(shape.state_width());
        for p in &parts {
            state.extend_from_slice(p.row(i));
        }
        let mut images = BTreeMap::new();
        for (cam, [h, w, c], frames) in &mut cameras {
            let px = frames.next().unwrap_or_default();
            let img = Image::new(*h, *w, *c, px)
                .map_err(|e| h5.value_error(&format!("{base}/obs/{}", cam.key), e.to_string()))?;
            images.insert(cam.name.clone(), img);
        }
        frames.push(Frame {
            frame_index: i,
            timestamp: i as f32 / file.fps,
            state,
            action: actions.row(i).to_vec(),
            images,
        });
    }
    let mut metadata = file.provenance.clone();
    metadata.insert(
        "source".into(),
        Value::from(file.path.display().to_string()),
    );
    metadata.insert("hdf5_group".into(), Value::from(base.clone()));
    let last = t - 1;
    let success = Some(dones.row(last)[0] != 0.0 || rewards.row(last)[0] > 0.0);
    let episode = Episode {
        index,
        task,
        frames,
        success,
        metadata,
    };
    episode
        .validate()
        .map_err(|e| h5.value_error(&base, e.to_string()))?;
    Ok(episode)
}
