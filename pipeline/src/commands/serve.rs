//! `stellar serve`: the fleet ingestion service in front of the learner.
//!
//! By default one process runs both: the ingestion service (`stellar-ingest`: robots upload
//! MCAP episodes over HTTPS, accepted ones are appended to `--dataset`) and the learner, a
//! `stellar run --follow` on that dataset, which learns each task as it completes. A restart
//! restarts both: the service appends what it had spooled, the learner continues the stream
//! from its position. `--ingest-only` runs the service alone (the learner can then be a
//! separate `stellar run --follow`).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use stellar_ingest::{
    CommitPolicy, HttpLimits, IngestConfig, IngestService, LearnerHook, LearnerStatus, TlsFiles,
};
use stellar_mcap::RecordingLimits;

use crate::checkpoint::{KNOWLEDGE, LATEST, MANIFEST, Manifest, run_dir};
use crate::commands::mcap_topics::McapTopicArgs;
use crate::commands::run::{config_origin, parse_variant, print_results, stop_on_signals};
use crate::config::{StellarConfig, Variant};
use crate::run::{Experiment, Start, run_experiment_with};

/// Arguments of `stellar serve`.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// The LeRobot v3.0 dataset uploads are appended to (created by the first upload when
    /// absent; then --fps is needed).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Tokens: a TOML `[robots]` table (robots upload) and an `[operators]` table (operators
    /// close tasks and end the stream) of id = "sha256:<hex of the token's SHA-256>"; read
    /// again whenever it changes, and a deleted file refuses every token.
    #[arg(long)]
    pub tokens: PathBuf,
    /// Address to listen on (port 0: any free port, printed at start). Plain HTTP only on
    /// loopback; anything else needs --tls-cert / --tls-key.
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub bind: SocketAddr,
    /// PEM certificate chain for HTTPS.
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key for HTTPS.
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// A task is complete after this many accepted episodes (later uploads of it are refused);
    /// without it only `POST /v1/tasks/close` completes tasks.
    #[arg(long)]
    pub episodes_per_task: Option<usize>,
    /// Where uploads wait, durable, until appended; default `<dataset>.ingest`.
    #[arg(long)]
    pub spool: Option<PathBuf>,
    /// Frame rate of a dataset the service creates (an existing dataset keeps its own).
    #[arg(long)]
    pub fps: Option<u32>,
    /// The MCAP topics of the state, the action and the instruction.
    #[command(flatten)]
    pub topics: McapTopicArgs,
    /// What a client may send and hold (sizes, uploads at once, episode length).
    #[command(flatten)]
    pub limits: Box<ServeLimitArgs>,
    /// Run the ingestion service only, no learner.
    #[arg(long)]
    pub ingest_only: bool,
    /// Learner: configuration file (TOML, over its preset).
    #[arg(long, conflicts_with = "preset")]
    pub config: Option<PathBuf>,
    /// Learner: shipped preset when no --config is given.
    #[arg(long, default_value = "cpu-small")]
    pub preset: String,
    /// Learner: variants (er, wo_vae, wo_ks, t_stellar, ts_stellar); default the configuration's.
    #[arg(long, value_delimiter = ',', value_parser = parse_variant)]
    pub variants: Vec<Variant>,
    /// Learner: seeds, comma separated; default the configuration's.
    #[arg(long, value_delimiter = ',')]
    pub seeds: Vec<u64>,
    /// Learner: timely worker threads.
    #[arg(short = 'w', long, default_value_t = 1)]
    pub workers: usize,
    /// The learner as process 0 of a timely cluster: the peers are `stellar run --follow
    /// --dataset <this dataset> -n N -p i` (same configuration and cluster flags).
    #[command(flatten)]
    pub cluster: crate::cluster::ClusterArgs,
    /// Learner: report folder (as `stellar run --out`).
    #[arg(long, default_value = "runs/serve")]
    pub out: PathBuf,
    /// Learner: Rerun recording (`.rrd` path, viewer URL or `none`); default `<out>/stellar.rrd`.
    #[arg(long, value_name = "PATH_OR_URL")]
    pub rerun: Option<String>,
}

/// `stellar serve`'s bounds on what clients send, and on the dataset's files (boxed in
/// [`ServeArgs`]: the command enum stays small).
#[derive(Debug, clap::Args)]
pub struct ServeLimitArgs {
    /// Largest upload accepted, in MiB.
    #[arg(long, default_value_t = 256)]
    pub max_upload_mb: usize,
    /// Uploads received at once; more are answered 503 with Retry-After.
    #[arg(long, default_value_t = HttpLimits::default().max_concurrent_uploads)]
    pub max_concurrent_uploads: usize,
    /// Bytes all uploads in progress may hold in memory together, in MiB; past it, 503 with
    /// Retry-After.
    #[arg(long, default_value_t = HttpLimits::default().max_buffered_bytes >> 20)]
    pub max_buffered_mb: usize,
    /// Longest recording accepted, in seconds (longer ones are refused, 422).
    #[arg(long, default_value_t = RecordingLimits::default().max_duration_ns / 1_000_000_000)]
    pub max_episode_seconds: u64,
    /// Uploads one robot may have in progress at once; more are answered 429 with
    /// Retry-After.
    #[arg(long, default_value_t = HttpLimits::default().max_uploads_per_robot)]
    pub max_uploads_per_robot: usize,
    /// Upload requests one robot may send a minute, sustained; more are answered 429 with
    /// Retry-After (the seconds until the next is taken).
    #[arg(long, default_value_t = HttpLimits::default().robot_uploads_per_minute)]
    pub robot_uploads_per_minute: u32,
    /// Upload requests one robot may send at once above its sustained rate.
    #[arg(long, default_value_t = HttpLimits::default().robot_upload_burst)]
    pub robot_upload_burst: u32,
    /// A data file of the dataset is closed once it passes this many MiB (LeRobot's
    /// `data_files_size_in_mb`).
    #[arg(long, default_value_t = CommitPolicy::default().data_file_mb)]
    pub data_file_mb: usize,
    /// Appends are committed to the dataset once no upload has arrived for this many
    /// milliseconds (or a task closes, or a data file is full).
    #[arg(long, default_value_t = CommitPolicy::default().idle.as_millis() as u64)]
    pub commit_idle_ms: u64,
    /// The longest, in seconds, an accepted upload waits (spooled) for its batch's commit.
    #[arg(long, default_value_t = CommitPolicy::default().max_delay.as_secs())]
    pub commit_max_delay_s: u64,
}

impl ServeArgs {
    /// The service's configuration.
    pub fn ingest_config(&self) -> IngestConfig {
        IngestConfig {
            dataset: self.dataset.clone(),
            spool: self.spool.clone(),
            tokens: self.tokens.clone(),
            bind: self.bind,
            tls: match (&self.tls_cert, &self.tls_key) {
                (Some(cert), Some(key)) => Some(TlsFiles {
                    cert: cert.clone(),
                    key: key.clone(),
                }),
                _ => None,
            },
            episodes_per_task: self.episodes_per_task,
            // The rate is replaced by the dataset's.
            layout: self.topics.layout(f64::from(self.fps.unwrap_or(30))),
            fps: self.fps,
            max_upload_bytes: self.limits.max_upload_mb.saturating_mul(1 << 20),
            limits: RecordingLimits {
                max_duration_ns: self
                    .limits
                    .max_episode_seconds
                    .saturating_mul(1_000_000_000),
                ..RecordingLimits::default()
            },
            http: HttpLimits {
                max_concurrent_uploads: self.limits.max_concurrent_uploads,
                max_buffered_bytes: self.limits.max_buffered_mb.saturating_mul(1 << 20),
                max_uploads_per_robot: self.limits.max_uploads_per_robot,
                robot_uploads_per_minute: self.limits.robot_uploads_per_minute,
                robot_upload_burst: self.limits.robot_upload_burst,
                ..HttpLimits::default()
            },
            commit: CommitPolicy {
                data_file_mb: self.limits.data_file_mb,
                idle: Duration::from_millis(self.limits.commit_idle_ms),
                max_delay: Duration::from_secs(self.limits.commit_max_delay_s),
            },
        }
    }
}

/// Runs `stellar serve`.
pub fn run(args: &ServeArgs) -> anyhow::Result<()> {
    // Check the learner's configuration before taking uploads.
    let learner_cfg = if args.ingest_only {
        None
    } else {
        Some(match &args.config {
            Some(path) => StellarConfig::from_file(path)?,
            None => StellarConfig::preset(&args.preset)?,
        })
    };
    let stop = stop_on_signals()?;
    let service = IngestService::open(args.ingest_config())?;
    println!(
        "stellar serve: listening on {}://{} (dataset {}, spool {}, {} spooled upload(s) recovered){}",
        service.scheme(),
        service.local_addr()?,
        args.dataset.display(),
        args.ingest_config().spool_dir().display(),
        service.recovered(),
        if args.ingest_only {
            ", ingest only"
        } else {
            ""
        }
    );
    let Some(cfg) = learner_cfg else {
        service.run_until(Arc::clone(&stop))?;
        println!("stellar serve: stopped");
        return Ok(());
    };
    let hook = service.learner_hook();
    let server_stop = Arc::clone(&stop);
    let server = std::thread::Builder::new()
        .name("stellar-serve".into())
        .spawn(move || service.run_until(server_stop))?;
    let exp = Experiment {
        dataset: args.dataset.clone(),
        tasks: Vec::new(),
        variants: if args.variants.is_empty() {
            vec![cfg.variant]
        } else {
            args.variants.clone()
        },
        seeds: if args.seeds.is_empty() {
            vec![cfg.seed]
        } else {
            args.seeds.clone()
        },
        workers: args.workers.max(1),
        cluster: {
            let cluster = crate::cluster::Cluster::from_args(&args.cluster)?;
            if !cluster.leads() {
                anyhow::bail!(
                    "stellar serve is process 0 of its cluster; run the peers with `stellar run \
                     --follow -n {} -p <i>` on the same dataset",
                    cluster.processes()
                );
            }
            cluster
        },
        out: args.out.clone(),
        rerun: crate::rerun_log::rerun_arg(args.rerun.as_deref(), &args.out)?,
        follow: Some(args.episodes_per_task),
        config_origin: config_origin(args.config.as_deref(), &args.preset),
        stop: Arc::clone(&stop),
    };
    let watcher = {
        let dir = run_dir(&exp.out, exp.variants[0].slug(), exp.seeds[0]);
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || watch_learner(&dir, &hook, &stop))
    };
    // A restart goes on from the last checkpoint: the learned tasks are not learned again.
    let learned = run_experiment_with(&cfg, &exp, &Start::Resume);
    // The learner is done (the stream ended, a signal, or an error): stop taking uploads.
    stop.store(true, Ordering::SeqCst);
    let served = server
        .join()
        .map_err(|_| anyhow::anyhow!("the ingestion service panicked"))?;
    let _ = watcher.join();
    let results = learned?;
    served?;
    if !results.is_empty() {
        print_results(&results);
        println!("report: {}", args.out.join("metrics.md").display());
    }
    println!("stellar serve: stopped");
    Ok(())
}

/// Fills the service's learner status from the run's latest checkpoint (tasks learned, the
/// last row of R, the knowledge space's K) once a second until `stop`.
fn watch_learner(dir: &Path, hook: &LearnerHook, stop: &AtomicBool) {
    let mut seen = String::new();
    while !stop.load(Ordering::SeqCst) {
        if let Ok(latest) = std::fs::read_to_string(dir.join(LATEST))
            && latest.trim() != seen
            && let Some(status) = learner_status(&dir.join(latest.trim()))
        {
            seen = latest.trim().to_string();
            hook.set(status);
        }
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// The learner's status from one checkpoint folder.
pub fn learner_status(checkpoint: &Path) -> Option<LearnerStatus> {
    let manifest: Manifest =
        serde_json::from_slice(&std::fs::read(checkpoint.join(MANIFEST)).ok()?).ok()?;
    // memoVB's state: the global summary's counts N_k have one entry per component.
    let knowledge_components = std::fs::read(checkpoint.join(KNOWLEDGE))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .and_then(|v| v["total"]["n"]["dim"][0].as_u64())
        .map(|k| k as usize);
    Some(LearnerStatus {
        tasks_learned: manifest.tasks_done,
        knowledge_components,
        latest_r_row: manifest.rows.last().cloned(),
        source: Some(checkpoint.display().to_string()),
    })
}
