//! The service under test, run on a thread of the test process on loopback.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use std::path::Path;

use stellar_ingest::tokens::hash_token;
use stellar_ingest::{HttpLimits, IngestConfig, IngestService};
use stellar_mcap::RecordingLimits;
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

/// Nanoseconds in a millisecond, and the wall-clock time the recordings start at.
pub const MS: u64 = 1_000_000;
/// Start of every recording (any; episodes are timed from their start).
pub const T0: u64 = 1_700_000_000_000_000_000;

/// One episode as a robot records it (the layout of [`joint_state_layout`]): `JointState`
/// state on `/joint_states` with joints `names` and command on `/joint_command` with as many
/// `cmd<i>` joints, at 20 Hz for `frames` steps, step `k`'s values `value(k, joint)` (state,
/// command); the instruction (and any extra keys) in the `task` metadata record.
pub fn recording_of(
    instruction: &str,
    names: &[String],
    frames: u64,
    value: impl Fn(u64, usize) -> (f64, f64),
    extra: &[(&str, &str)],
) -> Vec<u8> {
    let commands: Vec<String> = if names.len() == 1 {
        vec!["cmd".into()]
    } else {
        (0..names.len()).map(|i| format!("cmd{i}")).collect()
    };
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut w = mcap::Writer::new(BufWriter::new(&mut out)).unwrap();
        let schema = w
            .add_schema(
                "sensor_msgs/msg/JointState",
                "ros2msg",
                stellar_ros2::JOINT_STATE_DEFINITION.as_bytes(),
            )
            .unwrap();
        let state = w
            .add_channel(schema, "/joint_states", "cdr", &BTreeMap::new())
            .unwrap();
        let command = w
            .add_channel(schema, "/joint_command", "cdr", &BTreeMap::new())
            .unwrap();
        for k in 0..frames {
            let t = T0 + k * 50 * MS;
            let values: Vec<(f64, f64)> = (0..names.len()).map(|j| value(k, j)).collect();
            let st: Vec<f64> = values.iter().map(|v| v.0).collect();
            let cmd: Vec<f64> = values.iter().map(|v| v.1).collect();
            for (channel, joints, v) in [(state, names, &st), (command, &commands, &cmd)] {
                let data = stellar_ros2::encode_joint_state(t, "", joints, v);
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: channel,
                        sequence: k as u32,
                        log_time: t,
                        publish_time: t,
                    },
                    &data,
                )
                .unwrap();
            }
        }
        let mut task = BTreeMap::from([("instruction".to_string(), instruction.to_string())]);
        for (k, v) in extra {
            task.insert(k.to_string(), v.to_string());
        }
        w.write_metadata(&mcap::records::Metadata {
            name: "task".into(),
            metadata: task,
        })
        .unwrap();
        w.finish().unwrap();
    }
    out.into_inner()
}

/// The service's configuration in these tests: robots `r1` (`tok-1`) and `r2` (`tok-2`), operator
/// `ops` (`tok-ops`), a dataset created at 20 frames a second, uploads of at most 1 MiB.
pub fn config(dir: &Path, http: HttpLimits) -> IngestConfig {
    std::fs::write(
        dir.join("tokens.toml"),
        format!(
            "[robots]\nr1 = \"{}\"\nr2 = \"{}\"\n[operators]\nops = \"{}\"\n",
            hash_token("tok-1"),
            hash_token("tok-2"),
            hash_token("tok-ops")
        ),
    )
    .unwrap();
    IngestConfig {
        dataset: dir.join("dataset"),
        spool: None,
        tokens: dir.join("tokens.toml"),
        bind: "127.0.0.1:0".parse().unwrap(),
        tls: None,
        episodes_per_task: None,
        layout: joint_state_layout(),
        fps: Some(20),
        max_upload_bytes: 1 << 20,
        limits: RecordingLimits::default(),
        http,
        commit: stellar_ingest::CommitPolicy::default(),
    }
}

/// A client that reads every status as an answer.
pub fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(20)))
        .build()
        .into()
}

/// A request through ureq: (status, JSON body).
pub fn call(
    method: &str,
    url: &str,
    token: Option<&str>,
    body: Option<&[u8]>,
) -> (u16, serde_json::Value) {
    let a = agent();
    let mut resp = match (method, body) {
        ("GET", _) => {
            let mut r = a.get(url);
            if let Some(t) = token {
                r = r.header("Authorization", format!("Bearer {t}"));
            }
            r.call().unwrap()
        }
        (_, body) => {
            let mut r = a.post(url);
            if let Some(t) = token {
                r = r.header("Authorization", format!("Bearer {t}"));
            }
            r.send(body.unwrap_or(b"")).unwrap()
        }
    };
    let code = resp.status().as_u16();
    let text = resp.body_mut().read_to_string().unwrap();
    (
        code,
        serde_json::from_str(&text).unwrap_or(serde_json::Value::String(text)),
    )
}

/// Asserts the service answers an operator's status request.
pub fn status_ok(server: &Running) {
    let (code, body) = call("GET", &server.url("/v1/status"), Some("tok-ops"), None);
    assert_eq!(code, 200, "{body}");
}

/// Waits until upload `id` is in the dataset; its episode index.
pub fn wait_appended(server: &Running, id: &str) -> usize {
    let started = Instant::now();
    loop {
        let (code, info) = call(
            "GET",
            &server.url(&format!("/v1/episodes/{id}")),
            Some("tok-1"),
            None,
        );
        if code == 200 && info["state"] == "appended" {
            return info["episode_index"].as_u64().unwrap() as usize;
        }
        assert!(started.elapsed() < Duration::from_secs(30), "{id}: {info}");
        std::thread::sleep(Duration::from_millis(50));
    }
}
