//! `stellar import`: LIBERO / robomimic HDF5, AgiBot World HDF5 and MCAP recordings written as
//! a LeRobot v3.0 dataset (state, action, and the cameras the reader decodes as PNG images or,
//! with `--video av1|h264|hevc`, as MP4 video the way LeRobot stores them; AgiBot World's MP4
//! videos are not converted yet).

use std::path::PathBuf;

use anyhow::bail;
use stellar_data::EpisodeSource;
use stellar_hdf5::{Hdf5Config, Hdf5Source};
use stellar_lerobot::{EncoderSettings, VideoCodec};
use stellar_mcap::{McapSource, RecordingLayout};

use crate::commands::mcap_topics::McapTopicArgs;
use crate::import::{DatasetFormat, ImportRecord, detect, write_lerobot};

/// Arguments of `stellar import`.
#[derive(Debug, clap::Args)]
pub struct ImportArgs {
    /// What to convert: a LIBERO / robomimic `.hdf5` file or a folder of them (one task per
    /// file), an AgiBot World folder (`task_info/`, `proprio_stats/`), or an `.mcap` recording
    /// or a folder of them (one episode per file).
    pub input: PathBuf,
    /// The LeRobot v3.0 dataset to write (must not exist or be empty).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Leave the cameras out: a state-only dataset.
    #[arg(long)]
    pub no_images: bool,
    /// Store the cameras as MP4 video in this codec, as LeRobot does (`av1`: libsvtav1 at
    /// LeRobot's settings, yuv420p, g=2, crf=30; also `h264`, `hevc`); by default they are PNG
    /// images in the data files.
    #[arg(long, value_name = "CODEC", value_parser = parse_codec)]
    pub video: Option<VideoCodec>,
    /// LIBERO / robomimic: the instruction of every file's task, replacing the file's
    /// (robomimic files carry no language: by default the task is the environment's name).
    #[arg(long)]
    pub instruction: Option<String>,
    /// LIBERO / robomimic: the `obs/` datasets concatenated into the state, comma separated
    /// (default LIBERO `ee_states,gripper_states`; robomimic
    /// `robot0_eef_pos,robot0_eef_quat,robot0_gripper_qpos`).
    #[arg(long, value_delimiter = ',')]
    pub state_keys: Vec<String>,
    /// robomimic: only the demonstrations of this filter key (`mask/<key>`, e.g. `train`).
    #[arg(long)]
    pub filter_key: Option<String>,
    /// Frames per second, replacing the file's rate (HDF5), or the rate recordings are
    /// resampled to (MCAP, default 30).
    #[arg(long)]
    pub fps: Option<u32>,
    /// MCAP: the topics of the state, the action and the instruction.
    #[command(flatten)]
    pub topics: McapTopicArgs,
}

fn parse_codec(name: &str) -> Result<VideoCodec, String> {
    VideoCodec::from_name(name).ok_or_else(|| format!("unknown codec `{name}` (av1, h264, hevc)"))
}

impl ImportArgs {
    /// The video encoding `--video` asks for.
    pub fn video_settings(&self) -> Option<EncoderSettings> {
        self.video.map(EncoderSettings::with_codec)
    }

    /// The HDF5 readers' configuration these arguments ask for.
    pub fn hdf5_config(&self) -> Hdf5Config {
        let mut cfg = Hdf5Config::default();
        if self.no_images {
            cfg = cfg.without_cameras();
        }
        for layout in [&mut cfg.libero, &mut cfg.robomimic] {
            if !self.state_keys.is_empty() {
                layout.state_keys = self.state_keys.clone();
            }
            layout.instruction = self.instruction.clone();
            layout.filter_key = self.filter_key.clone();
            layout.fps = self.fps.map(|f| f as f32);
        }
        cfg.agibot.fps = self.fps.map(|f| f as f32);
        cfg
    }

    /// The MCAP recordings' layout these arguments ask for (resampled to `--fps`, default 30).
    pub fn mcap_layout(&self) -> RecordingLayout {
        self.topics.layout(f64::from(self.fps.unwrap_or(30)))
    }
}

/// Runs `stellar import`.
pub fn run(args: &ImportArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let mut progress = |n: usize| {
        if n.is_multiple_of(50) {
            eprintln!("  {n} episodes");
        }
    };
    let (summary, what) = match detect(&args.input) {
        Some(DatasetFormat::Hdf5) => {
            let mut source = Hdf5Source::open(&args.input, &args.hdf5_config())?;
            for w in source.warnings() {
                eprintln!("warning: {w}");
            }
            let record = ImportRecord::of(&source, !args.no_images)?;
            let what = format!(
                "{} ({}, {} tasks)",
                args.input.display(),
                source.format().name(),
                source.spec().tasks.len()
            );
            let summary = write_lerobot(
                &mut source,
                &args.input,
                &args.out,
                Some(&record),
                args.video_settings(),
                &mut progress,
            )?;
            (summary, what)
        }
        Some(DatasetFormat::Mcap) => {
            let layout = args.mcap_layout();
            let mut source = if args.input.is_dir() {
                McapSource::open_dir(&args.input, layout)?
            } else {
                McapSource::open(vec![args.input.clone()], layout)?
            };
            let what = format!("{} (MCAP)", args.input.display());
            let summary = write_lerobot(
                &mut source,
                &args.input,
                &args.out,
                None,
                args.video_settings(),
                &mut progress,
            )?;
            (summary, what)
        }
        Some(DatasetFormat::LeRobot) => {
            bail!("{} is a LeRobot dataset already", args.input.display())
        }
        None => bail!(
            "{}: neither HDF5 (a .hdf5 / .h5 file, a folder of them, an AgiBot World folder) nor MCAP",
            args.input.display()
        ),
    };
    println!(
        "wrote {} episodes, {} frames, {} tasks, {:.1} MB from {what} to {} in {:.1} s",
        summary.episodes,
        summary.frames,
        summary.tasks,
        summary.bytes as f64 / 1e6,
        summary.root.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
