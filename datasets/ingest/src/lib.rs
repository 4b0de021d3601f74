//! Fleet ingestion for Stellar: the service robots upload their recorded episodes to.
//!
//! One request uploads one episode as an MCAP file (ROS 2 `sensor_msgs/msg/JointState` state and
//! command topics and the instruction, the layout [`stellar_mcap::read_recording`] reads). The
//! service
//! - authenticates robots and operators by bearer token before reading any body ([`tokens`]:
//!   SHA-256 hashes, constant-time comparison, the file reloaded when it changes, a deleted file
//!   revoking every token); robots upload, only operators close tasks and end the stream;
//! - bounds what a client can hold: a `Content-Length` over the limit is refused before the body
//!   is read, uploads at once and the bytes they buffer are capped, so are each robot's uploads
//!   in progress and its request rate (429), headers and bodies have timeouts, and shutdown has
//!   a deadline ([`HttpLimits`]);
//! - validates the upload (readable MCAP within the [`RecordingLimits`](stellar_mcap::RecordingLimits),
//!   known schemas, finite values, the run's embodiment: [`Embodiment`]) and refuses a bad one
//!   with a 4xx naming the problem; the episode's `robot` and `source` metadata are written by
//!   the service, never taken from the upload;
//! - identifies an episode by the SHA-256 of its bytes, so the same content twice is one
//!   episode, and acknowledges only once the upload is on disk ([`Spool`]: synced, renamed,
//!   the folder synced);
//! - appends accepted episodes to the run's LeRobot dataset from one writer thread, in batches
//!   into bounded data files ([`CommitPolicy`]), with the ingest ledger
//!   (`meta/stellar_ingest.jsonl`, appended) published by the same atomic commit, so a restart
//!   appends exactly the spooled uploads the dataset does not hold;
//! - closes a task after `--episodes-per-task` episodes or on request, in the closing record
//!   `stellar run --follow` reads ([`StreamRecord`]);
//! - reports per robot and per task, and the learner's side through a [`LearnerHook`].
//!
//! HTTP is axum on hyper and tokio; TLS is rustls. Plain HTTP is refused on anything but a
//! loopback address ([`check_bind`]).

mod embodiment;
mod error;
mod http;
mod ledger;
mod log;
mod registry;
mod server;
mod service;
mod spool;
mod status;
mod stream;
mod tls;
pub mod tokens;
mod writer;

pub use embodiment::Embodiment;
pub use error::{Error, Result};
pub use http::HttpLimits;
pub use ledger::{LEDGER_FILE, LEGACY_LEDGER_FILE, Ledger, LedgerEntry};
pub use server::{CloseRequest, EpisodeInfo, Rejection, UploadReceipt};
pub use service::{IngestConfig, IngestService, check_bind};
pub use spool::{Spool, SpoolEntry, content_id, is_content_id};
pub use status::{LearnerHook, LearnerStatus, RobotStatus, StatusReport, TaskState, TaskStatus};
pub use stream::{STREAM_RECORD_FILE, StreamRecord, stream_record_path};
pub use tls::TlsFiles;
pub use tokens::{Principal, Role};
pub use writer::CommitPolicy;
