//! The service as a whole: configuration, start-up (rebuilding the registry and recovering the
//! spool), and serving until a shutdown signal.

use std::future::Future;
use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use stellar_lerobot::{LeRobotDataset, LeRobotWriter};
use stellar_mcap::{RecordingLayout, RecordingLimits, read_recording_with};

use crate::embodiment::Embodiment;
use crate::error::{Error, Result, io};
use crate::http::{Budget, HttpLimits, RobotGates, serve_connections};
use crate::ledger::Ledger;
use crate::log;
use crate::registry::{EpisodeState, Registry};
use crate::server::{App, router};
use crate::spool::Spool;
use crate::status::{LearnerHook, StatusReport};
use crate::stream::StreamRecord;
use crate::tls::{TlsFiles, acceptor};
use crate::tokens::TokenStore;
use crate::writer::{Command, CommitPolicy, DatasetWriter};

/// How the service runs.
#[derive(Clone, Debug)]
pub struct IngestConfig {
    /// The LeRobot v3.0 dataset episodes are appended to (created with the first upload when
    /// it does not exist).
    pub dataset: PathBuf,
    /// The spool folder; default `<dataset>.ingest` beside the dataset.
    pub spool: Option<PathBuf>,
    /// The tokens file (see [`crate::tokens`]).
    pub tokens: PathBuf,
    /// Address to listen on; port 0 picks a free port.
    pub bind: SocketAddr,
    /// TLS certificate and key; plain HTTP is allowed on a loopback address only.
    pub tls: Option<TlsFiles>,
    /// A task is complete after this many accepted episodes.
    pub episodes_per_task: Option<usize>,
    /// Which topics of an upload are the state, the action and the instruction (`rate_hz` is
    /// replaced by the dataset's rate).
    pub layout: RecordingLayout,
    /// Frames per second of a new dataset; an existing one keeps its own (a different value
    /// here is an error).
    pub fps: Option<u32>,
    /// Largest upload accepted, in bytes (a larger `Content-Length` is a 413 before the body
    /// is read).
    pub max_upload_bytes: usize,
    /// What one recording may hold (duration, frames, gaps, topics, sizes, instruction,
    /// metadata); a recording over them is a 422 naming the limit.
    pub limits: RecordingLimits,
    /// Timeouts and the bounds on uploads in progress.
    pub http: HttpLimits,
    /// When appends are committed to the dataset, and how large its data files grow.
    pub commit: CommitPolicy,
}

impl IngestConfig {
    /// The spool folder in use.
    pub fn spool_dir(&self) -> PathBuf {
        self.spool.clone().unwrap_or_else(|| {
            let mut name = self
                .dataset
                .file_name()
                .map(|n| n.to_os_string())
                .unwrap_or_else(|| "dataset".into());
            name.push(".ingest");
            self.dataset.with_file_name(name)
        })
    }
}

/// A started service: the registry rebuilt, the spool recovered, the writer running, the port
/// bound. [`serve`](Self::serve) answers requests.
pub struct IngestService {
    app: Arc<App>,
    writer: Option<std::thread::JoinHandle<()>>,
    listener: TcpListener,
    tls: Option<tokio_rustls::TlsAcceptor>,
    recovered: usize,
}

/// Refuses plain HTTP anywhere but loopback: tokens would cross the network in clear.
pub fn check_bind(bind: &SocketAddr, tls: bool) -> Result<()> {
    if !tls && !bind.ip().is_loopback() {
        return Err(Error::Config {
            flag: "--bind",
            message: format!(
                "{bind} is not a loopback address: plain HTTP would send the robots' tokens in clear; pass --tls-cert and --tls-key, or bind 127.0.0.1 / [::1]"
            ),
        });
    }
    Ok(())
}

impl IngestService {
    /// Starts the service: checks the configuration, opens the dataset for appending, rebuilds
    /// uploads, tasks and robots from the dataset, its ledger and the spool, queues the spooled
    /// uploads the dataset does not hold yet (recovery), and binds the address.
    pub fn open(cfg: IngestConfig) -> Result<Self> {
        check_bind(&cfg.bind, cfg.tls.is_some())?;
        if cfg.episodes_per_task == Some(0) {
            return Err(Error::Config {
                flag: "--episodes-per-task",
                message: "must be at least 1".into(),
            });
        }
        if cfg.commit.data_file_mb == 0 {
            return Err(Error::Config {
                flag: "--data-file-mb",
                message: "must be at least 1".into(),
            });
        }
        if let Err((field, message)) = cfg.http.check() {
            return Err(Error::Config {
                flag: match field {
                    "max_concurrent_uploads" => "--max-concurrent-uploads",
                    "max_uploads_per_robot" => "--max-uploads-per-robot",
                    "robot_uploads_per_minute" => "--robot-uploads-per-minute",
                    _ => "--robot-upload-burst",
                },
                message,
            });
        }
        let tls = cfg.tls.as_ref().map(acceptor).transpose()?;
        let tokens = TokenStore::open(&cfg.tokens)?;
        let exists = cfg.dataset.join("meta").join("info.json").exists();
        let mut registry = Registry {
            episodes_per_task: cfg.episodes_per_task,
            ..Registry::default()
        };
        let mut writer = None;
        let fps = if exists {
            let ds = LeRobotDataset::open(&cfg.dataset)?;
            let emb = Embodiment::of_dataset(&ds).map_err(|message| Error::Config {
                flag: "--dataset",
                message,
            })?;
            if let Some(f) = cfg.fps
                && f != emb.fps
            {
                return Err(Error::Config {
                    flag: "--fps",
                    message: format!(
                        "{f}, but the dataset {} has {} frames per second",
                        cfg.dataset.display(),
                        emb.fps
                    ),
                });
            }
            // Opening for append first removes what an interrupted commit left.
            let mut wcfg = emb.writer_config();
            wcfg.data_file_size_mb = cfg.commit.data_file_mb;
            let w = LeRobotWriter::append(&cfg.dataset, wcfg)?;
            // So does the ledger: lines of an append whose commit a kill prevented.
            crate::ledger::truncate_uncommitted(&cfg.dataset, w.committed_episodes())?;
            writer = Some(w);
            let ds = LeRobotDataset::open(&cfg.dataset)?;
            for t in &ds.spec().tasks {
                registry.task_mut(&t.instruction);
            }
            for m in ds.episodes() {
                for t in &m.tasks {
                    registry.task_mut(t).appended += 1;
                }
            }
            let fps = emb.fps;
            registry.embodiment = Some(emb);
            fps
        } else {
            cfg.fps.ok_or_else(|| Error::Config {
                flag: "--fps",
                message: format!(
                    "{} holds no dataset yet: give the frame rate of the dataset to create",
                    cfg.dataset.display()
                ),
            })?
        };
        let mut layout = cfg.layout.clone();
        layout.rate_hz = f64::from(fps);
        layout.validate()?;
        let ledger = Ledger::load(&cfg.dataset)?;
        let record = StreamRecord::load(&cfg.dataset)?;
        for t in &record.closed {
            registry.task_mut(t).closed = true;
        }
        registry.ended = record.ended;
        for e in &ledger.episodes {
            registry.episodes.insert(
                e.id.clone(),
                EpisodeState::Appended {
                    task: e.task.clone(),
                    index: e.episode_index,
                },
            );
            let r = registry.robot_mut(&e.robot);
            r.episodes += 1;
            r.bytes += e.bytes;
            r.last_upload_ms = r.last_upload_ms.max(Some(e.received_ms));
        }
        let spool_dir = cfg.spool_dir();
        let spool = Arc::new(Spool::open(&spool_dir)?);
        let mut recovery = Vec::new();
        for mut entry in spool.list()? {
            if registry.episodes.contains_key(&entry.id) {
                // Appended before the last stop; the spool file outlived the commit.
                spool.remove(&entry.id)?;
                continue;
            }
            if entry.task.is_empty() || registry.embodiment.is_none() {
                let rec =
                    read_recording_with(&spool.recording_path(&entry.id), &layout, &cfg.limits)?;
                entry.task = rec.instruction.clone();
                if registry.embodiment.is_none() {
                    registry.embodiment = Some(Embodiment::of_recording(&rec, fps));
                }
            }
            registry.task_mut(&entry.task).pending += 1;
            registry.episodes.insert(
                entry.id.clone(),
                EpisodeState::Spooled {
                    task: entry.task.clone(),
                },
            );
            let r = registry.robot_mut(&entry.robot);
            r.episodes += 1;
            r.bytes += entry.bytes;
            r.last_upload_ms = r.last_upload_ms.max(Some(entry.received_ms));
            recovery.push(entry);
        }
        let registry = Arc::new(Mutex::new(registry));
        let (tx, rx) = std::sync::mpsc::channel();
        let recovered = recovery.len();
        for entry in recovery {
            tx.send(Command::Append(entry))
                .map_err(|e| Error::WriterStopped(e.to_string()))?;
        }
        let dw = DatasetWriter {
            dataset: cfg.dataset.clone(),
            spool: Arc::clone(&spool),
            layout: layout.clone(),
            limits: cfg.limits.clone(),
            registry: Arc::clone(&registry),
            writer,
            committed: ledger.episodes.iter().map(|e| e.id.clone()).collect(),
            record,
            episodes_per_task: cfg.episodes_per_task,
            policy: cfg.commit.clone(),
        };
        let writer = std::thread::Builder::new()
            .name("stellar-ingest-writer".into())
            .spawn(move || dw.run(rx))
            .map_err(io("starting the dataset writer thread", &cfg.dataset))?;
        let listener = TcpListener::bind(cfg.bind).map_err(|e| Error::Config {
            flag: "--bind",
            message: format!("cannot listen on {}: {e}", cfg.bind),
        })?;
        listener
            .set_nonblocking(true)
            .map_err(io("configuring the listening socket", Path::new("--bind")))?;
        let app = Arc::new(App {
            tokens,
            spool,
            registry,
            layout,
            fps,
            queue: Mutex::new(Some(tx)),
            learner: LearnerHook::default(),
            max_upload_bytes: cfg.max_upload_bytes,
            limits: cfg.limits.clone(),
            upload_slots: Arc::new(tokio::sync::Semaphore::new(cfg.http.max_concurrent_uploads)),
            buffered: Budget::new(cfg.http.max_buffered_bytes),
            robots: RobotGates::new(&cfg.http),
            http: cfg.http.clone(),
        });
        Ok(Self {
            app,
            writer: Some(writer),
            listener,
            tls,
            recovered,
        })
    }

    /// The address listened on (the port chosen when the configuration's was 0).
    pub fn local_addr(&self) -> Result<SocketAddr> {
        self.listener
            .local_addr()
            .map_err(io("reading the listening address", Path::new("--bind")))
    }

    /// `https` or `http`.
    pub fn scheme(&self) -> &'static str {
        if self.tls.is_some() { "https" } else { "http" }
    }

    /// Spooled uploads queued for appending at start-up (recovered from an earlier run).
    pub fn recovered(&self) -> usize {
        self.recovered
    }

    /// The slot the learner fills for `/v1/status`.
    pub fn learner_hook(&self) -> LearnerHook {
        self.app.learner.clone()
    }

    /// The status report as `/v1/status` gives it.
    pub fn status(&self) -> StatusReport {
        let mut r = self
            .app
            .registry
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .report();
        r.learner = self.app.learner.get();
        r
    }

    /// Answers requests until `shutdown` completes, then stops accepting, lets the requests in
    /// progress finish (at most [`HttpLimits::shutdown_grace`]), lets the writer append what is
    /// queued and stops.
    pub async fn serve(
        mut self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<()> {
        let listener = tokio::net::TcpListener::from_std(
            self.listener
                .try_clone()
                .map_err(io("using the listening socket", Path::new("--bind")))?,
        )
        .map_err(io("using the listening socket", Path::new("--bind")))?;
        let app = router(Arc::clone(&self.app));
        let limits = self.app.http.clone();
        match self.tls.clone() {
            None => {
                serve_connections(
                    listener,
                    |tcp| async move { Some(tcp) },
                    app,
                    limits,
                    shutdown,
                )
                .await;
            }
            Some(acceptor) => {
                let accept = move |tcp: tokio::net::TcpStream| {
                    let acceptor = acceptor.clone();
                    async move {
                        match acceptor.accept(tcp).await {
                            Ok(tls) => Some(tls),
                            Err(e) => {
                                tracing::debug!("TLS handshake failed: {e}");
                                None
                            }
                        }
                    }
                };
                serve_connections(listener, accept, app, limits, shutdown).await;
            }
        }
        // The std listener this one was cloned from still holds the port: close it too.
        self.stop();
        log::info(format_args!("stopped"));
        Ok(())
    }

    /// Serves on a runtime of its own until `stop` is set (e.g. by SIGINT / SIGTERM).
    pub fn run_until(self, stop: Arc<AtomicBool>) -> Result<()> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(io("starting the async runtime", Path::new("--bind")))?;
        runtime.block_on(self.serve(async move {
            while !stop.load(Ordering::Relaxed) {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }))
    }

    fn stop(&mut self) {
        self.app
            .queue
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take();
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}

impl Drop for IngestService {
    fn drop(&mut self) {
        self.stop();
    }
}
