//! `meta/info.json`: version, rate, path templates and feature declarations.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use stellar_data::{DType, FeatureSpec};

use crate::error::{Error, Result};
use crate::keys;

/// On-disk layout generation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Version {
    /// v3.0: many episodes per file, episode table in parquet.
    V3,
    /// v2.0 / v2.1: one parquet file per episode, jsonl metadata.
    V2,
}

/// The parsed `meta/info.json`. Unknown keys are kept in `extra` so a rewrite loses nothing.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Info {
    /// `v3.0`, `v2.1`, ...
    pub codebase_version: String,
    /// Robot type, when declared.
    #[serde(default)]
    pub robot_type: Option<String>,
    /// Number of episodes.
    pub total_episodes: usize,
    /// Number of frames.
    pub total_frames: usize,
    /// Number of tasks.
    pub total_tasks: usize,
    /// Files (v3.0) or episodes (v2.x) per chunk folder.
    pub chunks_size: usize,
    /// Frames per second.
    pub fps: f64,
    /// Named splits (`"train": "0:4"`).
    #[serde(default)]
    pub splits: BTreeMap<String, String>,
    /// Data file path template.
    pub data_path: String,
    /// Video file path template (null when there are no videos).
    #[serde(default)]
    pub video_path: Option<String>,
    /// Feature declarations by key.
    pub features: BTreeMap<String, serde_json::Value>,
    /// Everything else (`total_videos`, `data_files_size_in_mb`, ...).
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

impl Info {
    /// Reads and parses `root/meta/info.json`.
    pub fn load(root: &Path) -> Result<Self> {
        let path = root.join(keys::INFO_PATH);
        let text = std::fs::read_to_string(&path).map_err(|source| Error::Io {
            action: "reading dataset info",
            path: path.clone(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|source| Error::Json { path, source })
    }

    /// The layout generation, or an error for versions this reader does not know.
    pub fn version(&self, root: &Path) -> Result<Version> {
        match self.codebase_version.as_str() {
            keys::V30 => Ok(Version::V3),
            keys::V21 | keys::V20 => Ok(Version::V2),
            other => Err(Error::field(
                root.join(keys::INFO_PATH),
                "codebase_version",
                format!("unsupported LeRobot version {other:?} (supported: v3.0, v2.1, v2.0)"),
            )),
        }
    }

    /// Feature declarations as [`FeatureSpec`]s, sorted by key.
    pub fn feature_specs(&self, root: &Path) -> Result<Vec<FeatureSpec>> {
        let path = root.join(keys::INFO_PATH);
        self.features
            .iter()
            .map(|(key, v)| parse_feature(&path, key, v))
            .collect()
    }
}

/// Parses one `features` entry: `{"dtype": ..., "shape": [...], "names": ...}`.
fn parse_feature(path: &Path, key: &str, v: &serde_json::Value) -> Result<FeatureSpec> {
    let field = format!("features.{key}");
    let dtype_name = v
        .get("dtype")
        .and_then(|d| d.as_str())
        .ok_or_else(|| Error::field(path, &field, "missing string `dtype`"))?;
    let dtype = DType::from_name(dtype_name)
        .ok_or_else(|| Error::field(path, &field, format!("unknown dtype {dtype_name:?}")))?;
    let shape = v
        .get("shape")
        .and_then(|s| s.as_array())
        .ok_or_else(|| Error::field(path, &field, "missing array `shape`"))?
        .iter()
        .map(|d| d.as_u64().map(|d| d as usize))
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| Error::field(path, &field, "`shape` holds a non-integer"))?;
    // `names` is a list, null, or (older datasets) a one-entry map such as {"motors": [...]}.
    let names = match v.get("names") {
        Some(serde_json::Value::Array(a)) => {
            a.iter().map(|n| n.as_str().map(String::from)).collect()
        }
        Some(serde_json::Value::Object(m)) if m.len() == 1 => m
            .values()
            .next()
            .and_then(|l| l.as_array())
            .and_then(|a| a.iter().map(|n| n.as_str().map(String::from)).collect()),
        _ => None,
    };
    Ok(FeatureSpec {
        key: key.to_string(),
        dtype,
        shape,
        names,
    })
}

/// Fills a LeRobot path template: `{name}` and `{name:0Nd}` placeholders.
pub fn fill_template(template: &str, vars: &[(&str, TemplateValue<'_>)]) -> Option<String> {
    let mut out = String::with_capacity(template.len() + 16);
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..].find('}')? + open;
        let spec = &rest[open + 1..close];
        let (name, fmt) = match spec.split_once(':') {
            Some((n, f)) => (n, Some(f)),
            None => (spec, None),
        };
        let value = vars.iter().find(|(n, _)| *n == name)?.1;
        match (value, fmt) {
            (TemplateValue::Int(i), Some(f)) => {
                let width: usize = f
                    .trim_start_matches('0')
                    .trim_end_matches('d')
                    .parse()
                    .ok()?;
                out.push_str(&format!("{i:0width$}"));
            }
            (TemplateValue::Int(i), None) => out.push_str(&i.to_string()),
            (TemplateValue::Str(s), _) => out.push_str(s),
        }
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Some(out)
}

/// A value substituted into a path template.
#[derive(Clone, Copy, Debug)]
pub enum TemplateValue<'a> {
    /// An index (formatted with the placeholder's zero padding).
    Int(usize),
    /// A string such as a video key.
    Str(&'a str),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_fill_padded_indices() {
        let p = fill_template(
            keys::VIDEO_PATH_V30,
            &[
                ("video_key", TemplateValue::Str("observation.images.top")),
                ("chunk_index", TemplateValue::Int(2)),
                ("file_index", TemplateValue::Int(17)),
            ],
        );
        assert_eq!(
            p.as_deref(),
            Some("videos/observation.images.top/chunk-002/file-017.mp4")
        );
        let v2 = fill_template(
            "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            &[
                ("episode_chunk", TemplateValue::Int(0)),
                ("episode_index", TemplateValue::Int(42)),
            ],
        );
        assert_eq!(v2.as_deref(), Some("data/chunk-000/episode_000042.parquet"));
        assert_eq!(fill_template("{missing}", &[]), None);
    }
}
