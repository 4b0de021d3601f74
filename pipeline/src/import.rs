//! Datasets held in other formats, as LeRobot v3.0 datasets: what `stellar import` writes, and
//! what `stellar run` learns from when given an HDF5 dataset (LIBERO / robomimic files, an
//! AgiBot World folder).
//!
//! A run on an HDF5 dataset imports it once into `<out>/imported/<name>/` and learns from that
//! copy through the same feed as any LeRobot dataset (held-out episodes, worker shards,
//! checkpoints and `--resume` work unchanged). The copy carries `meta/stellar_import.json`
//! (the source, its layout and each file's size and modification time); a later run with the
//! same `--out` reuses it when the record matches and refuses a copy made from other data.
//!
//! Cameras: images the reader decodes (LIBERO's and robomimic's `obs/*` RGB arrays) are
//! written as LeRobot `image` features (PNG in parquet), or, with `stellar import --video av1`,
//! as LeRobot `video` features (one AV1 MP4 per camera and data file, LeRobot's encoder
//! settings). AgiBot World's MP4 cameras are decoded a frame per timestamp and written the same
//! ways. A video dataset places frame i at i / fps (LeRobot's rule); recorded timestamps that
//! jitter by less than half a frame around it (AgiBot World's do, by about 0.2 ms a step) are
//! written at i / fps, as AgiBot World's own LeRobot conversion does; larger gaps stay an error.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use stellar_data::{DType, EpisodeSource};
use stellar_hdf5::{Hdf5Config, Hdf5Source, is_hdf5_dataset};
use stellar_lerobot::{
    CameraSpec, EncoderSettings, LeRobotWriter, WriteSummary, WriterConfig, keys,
};

/// The name of the import record in the written dataset's `meta/`.
pub const IMPORT_RECORD: &str = "stellar_import.json";

/// What a dataset path holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DatasetFormat {
    /// A LeRobot v3.0 / v2.1 dataset (`meta/info.json`).
    LeRobot,
    /// HDF5: a LIBERO / robomimic file or folder of files, or an AgiBot World folder.
    Hdf5,
    /// MCAP recordings: one `.mcap` file, or a folder of them.
    Mcap,
}

/// What `path` holds, by its names: a LeRobot dataset first, then HDF5, then MCAP; `None`
/// when it is none of them.
pub fn detect(path: &Path) -> Option<DatasetFormat> {
    if path.join("meta").join("info.json").is_file() {
        return Some(DatasetFormat::LeRobot);
    }
    if is_hdf5_dataset(path) {
        return Some(DatasetFormat::Hdf5);
    }
    let is_mcap = |p: &Path| p.is_file() && p.extension().is_some_and(|e| e == "mcap");
    if is_mcap(path)
        || std::fs::read_dir(path)
            .is_ok_and(|entries| entries.flatten().any(|e| is_mcap(&e.path())))
    {
        return Some(DatasetFormat::Mcap);
    }
    None
}

/// The LeRobot writer's configuration for the episodes of `spec`: its rate (a whole number of
/// frames per second), state and action names, and its image features as cameras.
pub fn writer_config(
    spec: &stellar_data::DatasetSpec,
    origin: &Path,
) -> anyhow::Result<WriterConfig> {
    let fps = spec.fps.round();
    if !(fps >= 1.0 && (spec.fps - fps).abs() < 1e-3) {
        bail!(
            "{}: {} frames per second is not a whole number (LeRobot stores an integer fps)",
            origin.display(),
            spec.fps
        );
    }
    let names = |key: &str| -> anyhow::Result<Vec<String>> {
        let f = spec
            .feature(key)
            .with_context(|| format!("{}: no `{key}` feature", origin.display()))?;
        Ok(match &f.names {
            Some(n) if n.len() == f.numel() => n.clone(),
            _ => (0..f.numel()).map(|i| format!("{key}_{i}")).collect(),
        })
    };
    let mut cameras = Vec::new();
    for f in spec.cameras() {
        if f.dtype != DType::Image {
            bail!(
                "{}: `{}` is a video feature, which import does not write",
                origin.display(),
                f.key
            );
        }
        let (Some(&height), Some(&width)) = (f.shape.first(), f.shape.get(1)) else {
            bail!("{}: `{}` has shape {:?}", origin.display(), f.key, f.shape);
        };
        cameras.push(CameraSpec {
            name: keys::camera_name(&f.key).to_string(),
            height,
            width,
        });
    }
    let mut cfg = WriterConfig::new(
        fps as u32,
        names(keys::STATE)?,
        names(keys::ACTION)?,
        cameras,
    );
    cfg.robot_type = spec.robot_type.clone();
    Ok(cfg)
}

/// Writes every episode of `source` into a new LeRobot v3.0 dataset at `out` (which must not
/// exist or be empty), with `record` as `meta/stellar_import.json` when given, cameras as
/// video encoded with `video` when given (else PNG images); calls `progress` with the count
/// after each episode. A failed import removes the folder it made.
pub fn write_lerobot(
    source: &mut dyn EpisodeSource,
    origin: &Path,
    out: &Path,
    record: Option<&ImportRecord>,
    video: Option<EncoderSettings>,
    progress: &mut dyn FnMut(usize),
) -> anyhow::Result<WriteSummary> {
    let cfg = writer_config(source.spec(), origin)?.with_video(video);
    let fresh = !out.exists();
    let written = write_all(source, out, cfg, record, progress);
    if written.is_err() && fresh {
        // Nothing was committed: leave no half-written folder behind.
        let _ = std::fs::remove_dir_all(out);
    }
    written
}

fn write_all(
    source: &mut dyn EpisodeSource,
    out: &Path,
    cfg: WriterConfig,
    record: Option<&ImportRecord>,
    progress: &mut dyn FnMut(usize),
) -> anyhow::Result<WriteSummary> {
    let video = cfg.video.is_some() && !cfg.cameras.is_empty();
    let dt = 1.0 / f64::from(cfg.fps.max(1));
    let mut writer = LeRobotWriter::create(out, cfg)?;
    if let Some(r) = record {
        writer.stage_meta_file(IMPORT_RECORD, serde_json::to_vec_pretty(r)?)?;
    }
    let mut n = 0;
    for episode in source {
        let mut episode = episode.map_err(|e| anyhow::anyhow!("{e}"))?;
        if video {
            retime(&mut episode, dt);
        }
        writer
            .add_episode(&episode)
            .with_context(|| format!("writing episode {} to {}", episode.index, out.display()))?;
        n += 1;
        progress(n);
    }
    if n == 0 {
        bail!("no episodes to import into {}", out.display());
    }
    Ok(writer.finish()?)
}

/// Frame i at exactly i * dt when every frame is within half a frame of it (else unchanged,
/// and the writer's check names the frame).
fn retime(episode: &mut stellar_data::Episode, dt: f64) {
    let near = episode
        .frames
        .iter()
        .enumerate()
        .all(|(i, f)| (f64::from(f.timestamp) - i as f64 * dt).abs() < 0.5 * dt);
    if near {
        for (i, f) in episode.frames.iter_mut().enumerate() {
            f.timestamp = (i as f64 * dt) as f32;
        }
    }
}

/// One source file: its path, size and modification time.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SourceFile {
    /// The file.
    pub path: PathBuf,
    /// Its size in bytes.
    pub bytes: u64,
    /// Its modification time, nanoseconds since the epoch (0 when unknown).
    pub modified_ns: u128,
}

/// Where an imported dataset came from (`meta/stellar_import.json`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImportRecord {
    /// The source as given, made absolute.
    pub source: PathBuf,
    /// Its layout (`libero`, `robomimic`, `agibot`).
    pub layout: String,
    /// Whether cameras were imported.
    pub cameras: bool,
    /// Every file read.
    pub files: Vec<SourceFile>,
}

impl ImportRecord {
    /// The record of `source` as it is on disk now.
    pub fn of(source: &Hdf5Source, cameras: bool) -> anyhow::Result<Self> {
        let files = source
            .files()
            .into_iter()
            .map(|path| {
                let meta = std::fs::metadata(&path)
                    .with_context(|| format!("{}: cannot stat", path.display()))?;
                let modified_ns = meta
                    .modified()
                    .ok()
                    .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                    .map_or(0, |d| d.as_nanos());
                Ok(SourceFile {
                    path,
                    bytes: meta.len(),
                    modified_ns,
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(Self {
            source: std::path::absolute(source.root())?,
            layout: source.format().name().to_string(),
            cameras,
            files,
        })
    }
}

/// The folder `stellar run` imports `source` into under `out`: `<out>/imported/<file or
/// folder name>`.
pub fn import_dir(source: &Path, out: &Path) -> PathBuf {
    let name = source
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "dataset".into());
    out.join("imported").join(name)
}

/// The LeRobot dataset `stellar run` learns from for `dataset`: itself when it is one; for an
/// HDF5 dataset, its import under `out` (made now, or reused when its record matches).
pub fn resolve_dataset(dataset: &Path, out: &Path) -> anyhow::Result<PathBuf> {
    if detect(dataset) != Some(DatasetFormat::Hdf5) {
        return Ok(dataset.to_path_buf());
    }
    let cfg = Hdf5Config::default();
    let mut source = Hdf5Source::open(dataset, &cfg)?;
    let record = ImportRecord::of(&source, true)?;
    let target = import_dir(dataset, out);
    let record_path = target.join("meta").join(IMPORT_RECORD);
    if record_path.is_file() {
        let text = std::fs::read_to_string(&record_path)
            .with_context(|| format!("{}: cannot read", record_path.display()))?;
        let have: ImportRecord = serde_json::from_str(&text)
            .with_context(|| format!("{}: not an import record", record_path.display()))?;
        if have == record {
            return Ok(target);
        }
        bail!(
            "{} was imported from other data than {} (or the files changed since); remove it or choose another --out",
            target.display(),
            dataset.display()
        );
    }
    if target.exists() {
        // An import that did not finish: nothing was committed, start it again.
        std::fs::remove_dir_all(&target)
            .with_context(|| format!("removing the unfinished import {}", target.display()))?;
    }
    for w in source.warnings() {
        eprintln!("warning: {w}");
    }
    eprintln!(
        "importing {} ({}, {} episodes) into {}",
        dataset.display(),
        source.format().name(),
        source.spec().num_episodes,
        target.display()
    );
    write_lerobot(
        &mut source,
        dataset,
        &target,
        Some(&record),
        None,
        &mut |_| {},
    )?;
    Ok(target)
}
