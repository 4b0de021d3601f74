//! Feature specifications: what a dataset's columns hold.

use serde::{Deserialize, Serialize};

use crate::episode::Task;

/// Element type of a feature, following LeRobot's `info.json` dtype names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    /// 32-bit float.
    Float32,
    /// 64-bit float.
    Float64,
    /// 64-bit signed integer.
    Int64,
    /// 32-bit signed integer.
    Int32,
    /// Boolean.
    Bool,
    /// UTF-8 string.
    String,
    /// Image stored in the tabular data (PNG bytes in LeRobot).
    Image,
    /// Image stream stored as a video file next to the tabular data.
    Video,
}

impl DType {
    /// Parses a LeRobot dtype name (`float32`, `int64`, `image`, `video`, ...).
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "float32" => Self::Float32,
            "float64" => Self::Float64,
            "int64" => Self::Int64,
            "int32" => Self::Int32,
            "bool" => Self::Bool,
            "string" => Self::String,
            "image" => Self::Image,
            "video" => Self::Video,
            _ => return None,
        })
    }

    /// The LeRobot dtype name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Float32 => "float32",
            Self::Float64 => "float64",
            Self::Int64 => "int64",
            Self::Int32 => "int32",
            Self::Bool => "bool",
            Self::String => "string",
            Self::Image => "image",
            Self::Video => "video",
        }
    }

    /// True for camera features (stored as images or video).
    pub fn is_visual(self) -> bool {
        matches!(self, Self::Image | Self::Video)
    }
}

/// One feature (column) of a dataset: key, dtype, shape and per-dimension names.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FeatureSpec {
    /// Column key, e.g. `observation.state` or `observation.images.corner2`.
    pub key: String,
    /// Element type.
    pub dtype: DType,
    /// Shape of one frame's value (`[39]`, `[64, 64, 3]`, `[1]` for scalars).
    pub shape: Vec<usize>,
    /// Per-dimension names (joint names, or `height/width/channels`), when declared.
    pub names: Option<Vec<String>>,
}

impl FeatureSpec {
    /// Number of scalar elements in one frame's value.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// What a dataset holds: rate, robot, features, tasks and counts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetSpec {
    /// Frames per second.
    pub fps: f32,
    /// Robot type, when declared.
    pub robot_type: Option<String>,
    /// All features in declaration order.
    pub features: Vec<FeatureSpec>,
    /// The task table.
    pub tasks: Vec<Task>,
    /// Number of episodes.
    pub num_episodes: usize,
    /// Number of frames over all episodes.
    pub num_frames: usize,
}

impl DatasetSpec {
    /// The feature with this key, if any.
    pub fn feature(&self, key: &str) -> Option<&FeatureSpec> {
        self.features.iter().find(|f| f.key == key)
    }

    /// Camera features (image or video dtype).
    pub fn cameras(&self) -> impl Iterator<Item = &FeatureSpec> {
        self.features.iter().filter(|f| f.dtype.is_visual())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dtype_names_round_trip() {
        for d in [
            DType::Float32,
            DType::Float64,
            DType::Int64,
            DType::Int32,
            DType::Bool,
            DType::String,
            DType::Image,
            DType::Video,
        ] {
            assert_eq!(DType::from_name(d.name()), Some(d));
        }
        assert_eq!(DType::from_name("float16"), None);
    }

    #[test]
    fn numel_is_product_of_shape() {
        let f = FeatureSpec {
            key: "observation.images.corner2".into(),
            dtype: DType::Image,
            shape: vec![64, 64, 3],
            names: None,
        };
        assert_eq!(f.numel(), 12288);
    }
}
