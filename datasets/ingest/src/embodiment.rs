//! The run's embodiment (what every uploaded episode must match) and the checks of one upload
//! against it.
//!
//! An existing dataset fixes it: its rate, its `observation.state` and `action` joint names and
//! its cameras. A dataset the service creates takes it from the first accepted upload (its
//! joint names, the service's rate, no cameras: the MCAP reader reads joint topics).

use stellar_data::DType;
use stellar_lerobot::{CameraSpec, LeRobotDataset, WriterConfig, keys};
use stellar_mcap::Recording;

/// The state and action layout, rate and cameras every episode of the dataset has.
#[derive(Clone, Debug, PartialEq)]
pub struct Embodiment {
    /// Frames per second.
    pub fps: u32,
    /// `observation.state` joint names, in order.
    pub state_names: Vec<String>,
    /// `action` joint names, in order.
    pub action_names: Vec<String>,
    /// Cameras of the dataset (uploads carry none yet, so a dataset with cameras refuses them).
    pub cameras: Vec<CameraSpec>,
}

fn names(ds: &LeRobotDataset, key: &str) -> Result<Vec<String>, String> {
    let f = ds.spec().feature(key).ok_or_else(|| {
        format!(
            "{}: the dataset has no `{key}` feature",
            ds.root().display()
        )
    })?;
    Ok(match &f.names {
        Some(n) if n.len() == f.numel() => n.clone(),
        _ => (0..f.numel()).map(|i| format!("{key}[{i}]")).collect(),
    })
}

impl Embodiment {
    /// The embodiment of an existing dataset.
    pub fn of_dataset(ds: &LeRobotDataset) -> Result<Self, String> {
        let spec = ds.spec();
        let fps = spec.fps.round();
        if !(fps >= 1.0 && (f64::from(spec.fps) - f64::from(fps)).abs() < 1e-6) {
            return Err(format!(
                "{}: fps {} is not a whole number of frames per second",
                ds.root().display(),
                spec.fps
            ));
        }
        let mut cameras = Vec::new();
        for f in spec.cameras() {
            if f.dtype == DType::Video {
                return Err(format!(
                    "{}: `{}` is a video feature; the service appends to image or state-only datasets",
                    ds.root().display(),
                    f.key
                ));
            }
            let [h, w] = [f.shape.first().copied(), f.shape.get(1).copied()];
            cameras.push(CameraSpec {
                name: keys::camera_name(&f.key).to_string(),
                height: h.unwrap_or(0),
                width: w.unwrap_or(0),
            });
        }
        Ok(Self {
            fps: fps as u32,
            state_names: names(ds, keys::STATE)?,
            action_names: names(ds, keys::ACTION)?,
            cameras,
        })
    }

    /// The embodiment a new dataset takes from its first upload.
    pub fn of_recording(rec: &Recording, fps: u32) -> Self {
        Self {
            fps,
            state_names: rec.state_names.clone(),
            action_names: rec.action_names.clone(),
            cameras: Vec::new(),
        }
    }

    /// The writer configuration of the dataset.
    pub fn writer_config(&self) -> WriterConfig {
        WriterConfig::new(
            self.fps,
            self.state_names.clone(),
            self.action_names.clone(),
            self.cameras.clone(),
        )
    }

    /// Checks that `rec` matches: the same number of state and action values, the same joint
    /// names in the same order, the dataset's cameras. The message names the first difference.
    pub fn check(&self, rec: &Recording) -> Result<(), String> {
        for (what, key, have, want) in [
            ("state", keys::STATE, &rec.state_names, &self.state_names),
            (
                "action",
                keys::ACTION,
                &rec.action_names,
                &self.action_names,
            ),
        ] {
            if have.len() != want.len() {
                return Err(format!(
                    "wrong dimension: the {what} has {} values, the dataset's `{key}` has {}",
                    have.len(),
                    want.len()
                ));
            }
            if let Some(i) = (0..have.len()).find(|&i| have[i] != want[i]) {
                return Err(format!(
                    "embodiment mismatch: {what} joint {i} is `{}`, the dataset's `{key}` has `{}` there",
                    have[i], want[i]
                ));
            }
        }
        let have: Vec<&String> = rec
            .frames
            .first()
            .map(|f| f.images.keys().collect())
            .unwrap_or_default();
        let want: Vec<&String> = self.cameras.iter().map(|c| &c.name).collect();
        if have != want {
            return Err(format!(
                "embodiment mismatch: the upload has cameras {have:?}, the dataset {want:?}"
            ));
        }
        Ok(())
    }
}
