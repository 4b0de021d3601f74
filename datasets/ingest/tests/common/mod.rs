//! The service under test, run on a thread of the test process on loopback.

#![allow(dead_code)]

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use stellar_ingest::{IngestConfig, IngestService};
use stellar_mcap::{InstructionSource, RecordingLayout};

/// A running service; dropping it stops the service and joins its thread.
pub struct Running {
    pub addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Running {
    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    /// Stops the service; how long it took.
    pub fn stop(mut self) -> Duration {
        let started = Instant::now();
        self.stop.store(true, Ordering::SeqCst);
        self.thread.take().unwrap().join().unwrap();
        started.elapsed()
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
    }
}

/// Opens the service for `cfg` and runs it until the returned handle is stopped or dropped.
pub fn start(cfg: IngestConfig) -> Running {
    let service = IngestService::open(cfg).unwrap();
    let addr = service.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let s = Arc::clone(&stop);
    let thread = std::thread::spawn(move || service.run_until(s).unwrap());
    Running {
        addr,
        stop,
        thread: Some(thread),
    }
}

/// The fleet's layout in these tests: `JointState` on `/joint_states` and `/joint_command` at
/// 20 Hz, the instruction in the `task` metadata record.
pub fn joint_state_layout() -> RecordingLayout {
    RecordingLayout {
        state_topics: vec!["/joint_states".into()],
        action_topics: vec!["/joint_command".into()],
        instruction: InstructionSource::Metadata {
            name: "task".into(),
            key: "instruction".into(),
        },
        rate_hz: 20.0,
        cameras: Vec::new(),
    }
}
