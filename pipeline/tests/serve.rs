//! `stellar serve` as robots meet it: the real binary on 127.0.0.1, a real HTTP client (ureq),
//! recordings written by the robot sink's MCAP log (ROS 2 JointState over CDR), content ids
//! and token hashes computed by coreutils' `sha256sum`, and the dataset read back with
//! Stellar's LeRobot reader, values compared with what the robots recorded.
//!
//! - uploads accepted, a duplicate absorbed (same id), 401 without a valid token and nothing on
//!   disk, truncated / NaN / wrong-dimension / wrong-embodiment / unknown-schema uploads 4xx
//!   with messages, `--episodes-per-task` closing a task, a close request ending the stream;
//! - a crash after the acknowledgement (a crash point before the append, and SIGKILL): after a
//!   restart every acknowledged episode is in the dataset exactly once, and a retry is absorbed;
//! - HTTPS with a self-signed certificate made here (rcgen); plain HTTP refused off loopback.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use stellar_lerobot::LeRobotDataset;
use stellar_robot::{CommandTransport, JointCommand, McapLog};

mod common;
use common::sha256sum;

const STATE: [&str; 2] = ["j1", "j2"];
const ACTION: [&str; 1] = ["cmd"];
const PERIOD_NS: u64 = 50_000_000; // 20 Hz
const T0: u64 = 1_700_000_000_000_000_000;

/// One recorded episode: what the robot logged, and the file.
struct Recorded {
    instruction: String,
    state: Vec<Vec<f64>>,
    action: Vec<Vec<f64>>,
    bytes: Vec<u8>,
}

/// Records `frames` control steps of a deterministic motion (seed `s`) through the robot sink's
/// MCAP log: the state on `/joint_states`, the command on `/joint_command`, the instruction in
/// the `task` metadata record.
fn record(dir: &Path, instruction: &str, s: f64, frames: usize, state_names: &[&str]) -> Recorded {
    let path = dir.join(format!("rec-{}.mcap", s.to_bits()));
    let mut log = McapLog::create(&path).unwrap();
    let mut state = Vec::new();
    let mut action = Vec::new();
    for k in 0..frames {
        let t = k as f64 * 0.05;
        let st: Vec<f64> = (0..state_names.len())
            .map(|j| (t + s + j as f64).sin())
            .collect();
        let ac = vec![0.25 * t - s];
        let stamp_ns = T0 + k as u64 * PERIOD_NS;
        log.send(&JointCommand {
            topic: "/joint_states".into(),
            stamp_ns,
            names: state_names.iter().map(|n| n.to_string()).collect(),
            positions: st.clone(),
        })
        .unwrap();
        log.send(&JointCommand {
            topic: "/joint_command".into(),
            stamp_ns,
            names: ACTION.iter().map(|n| n.to_string()).collect(),
            positions: ac.clone(),
        })
        .unwrap();
        state.push(st);
        action.push(ac);
    }
    log.write_metadata(
        "task",
        BTreeMap::from([
            ("instruction".to_string(), instruction.to_string()),
            ("success".to_string(), "true".to_string()),
        ]),
    )
    .unwrap();
    log.finish().unwrap();
    Recorded {
        instruction: instruction.into(),
        state,
        action,
        bytes: std::fs::read(&path).unwrap(),
    }
}

/// A recording whose state topic is a `geometry_msgs/msg/Twist`, written with the mcap crate.
fn unknown_schema() -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut w = mcap::Writer::new(&mut out).unwrap();
        let schema = w
            .add_schema("geometry_msgs/msg/Twist", "ros2msg", b"float64 x\n")
            .unwrap();
        let ch = w
            .add_channel(schema, "/joint_states", "cdr", &BTreeMap::new())
            .unwrap();
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: 0,
                log_time: T0,
                publish_time: T0,
            },
            &[0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
        )
        .unwrap();
        w.finish().unwrap();
    }
    out.into_inner()
}

/// The operator's token every tokens file here lists (`[operators] ops`).
const OPS: &str = "tok-ops";

fn write_tokens(path: &Path, robots: &[(&str, &str)]) {
    let mut text = String::from("[robots]\n");
    for (id, token) in robots {
        text.push_str(&format!(
            "{id} = \"sha256:{}\"\n",
            sha256sum(token.as_bytes())
        ));
    }
    text.push_str(&format!(
        "[operators]\nops = \"sha256:{}\"\n",
        sha256sum(OPS.as_bytes())
    ));
    std::fs::write(path, text).unwrap();
}

/// A running `stellar serve`.
struct Server {
    child: Child,
    base: String,
    lines: Arc<std::sync::Mutex<Vec<String>>>,
    /// What it wrote to standard error (its log), drained so that it never blocks on a pipe.
    log: Arc<std::sync::Mutex<Vec<String>>>,
}

impl Server {
    fn start(args: &[&str], env: &[(&str, &str)]) -> Self {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_stellar"));
        cmd.arg("serve")
            .args(args)
            .env_remove("STELLAR_CRASH_AT")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().unwrap();
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut first = String::new();
        out.read_line(&mut first).unwrap();
        if !first.contains("listening on") {
            let _ = child.kill();
            let mut err = String::new();
            std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
            panic!("stellar serve did not start: {first}\n{err}");
        }
        let base = first
            .split_whitespace()
            .find(|w| w.contains("://"))
            .unwrap()
            .to_string();
        let lines = Arc::new(std::sync::Mutex::new(vec![first.clone()]));
        let keep = Arc::clone(&lines);
        std::thread::spawn(move || {
            for l in out.lines().map_while(Result::ok) {
                keep.lock().unwrap().push(l);
            }
        });
        let log = Arc::new(std::sync::Mutex::new(Vec::new()));
        let keep = Arc::clone(&log);
        let err = BufReader::new(child.stderr.take().unwrap());
        std::thread::spawn(move || {
            for l in err.lines().map_while(Result::ok) {
                keep.lock().unwrap().push(l);
            }
        });
        Self {
            child,
            base,
            lines,
            log,
        }
    }

    /// The log lines so far that contain every one of `parts`.
    fn logged(&self, parts: &[&str]) -> Vec<String> {
        self.log
            .lock()
            .unwrap()
            .iter()
            .filter(|l| parts.iter().all(|p| l.contains(p)))
            .cloned()
            .collect()
    }

    fn first_line(&self) -> String {
        self.lines.lock().unwrap()[0].clone()
    }

    /// SIGTERM, then waits for a clean exit.
    fn stop(mut self) {
        Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap();
        let status = wait_exit(&mut self.child, Duration::from_secs(30));
        assert!(status.success(), "stellar serve exited with {status}");
    }

    /// SIGKILL: no chance to finish anything.
    fn kill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

fn wait_exit(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let started = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(
            started.elapsed() < limit,
            "process did not exit in {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(30)))
        .build()
        .into()
}

/// POST an upload; (status, JSON body).
fn upload(
    agent: &ureq::Agent,
    base: &str,
    token: Option<&str>,
    bytes: &[u8],
) -> (u16, serde_json::Value) {
    let mut req = agent.post(format!("{base}/v1/episodes"));
    if let Some(t) = token {
        req = req.header("Authorization", format!("Bearer {t}"));
    }
    let mut resp = req.send(bytes).unwrap();
    let status = resp.status().as_u16();
    (
        status,
        serde_json::from_str(&resp.body_mut().read_to_string().unwrap()).unwrap(),
    )
}

fn get(agent: &ureq::Agent, base: &str, token: &str, path: &str) -> (u16, serde_json::Value) {
    let mut resp = agent
        .get(format!("{base}{path}"))
        .header("Authorization", format!("Bearer {token}"))
        .call()
        .unwrap();
    (
        resp.status().as_u16(),
        serde_json::from_str(&resp.body_mut().read_to_string().unwrap()).unwrap(),
    )
}

/// Waits until upload `id` is in the dataset.
fn wait_appended(agent: &ureq::Agent, base: &str, token: &str, id: &str) -> usize {
    let started = Instant::now();
    loop {
        let (code, info) = get(agent, base, token, &format!("/v1/episodes/{id}"));
        if code == 200 && info["state"] == "appended" {
            return info["episode_index"].as_u64().unwrap() as usize;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "{id} not appended: {info}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.extend(files_under(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

/// An episode as (instruction, state rows, action rows).
type Rows = (String, Vec<Vec<f32>>, Vec<Vec<f32>>);

/// The dataset's episodes.
fn read_dataset(root: &Path) -> Vec<Rows> {
    let ds = LeRobotDataset::open(root).unwrap();
    (0..ds.episodes().len())
        .map(|p| {
            let ep = ds.read_episode(p).unwrap();
            (
                ep.task.instruction.clone(),
                ep.frames.iter().map(|f| f.state.clone()).collect(),
                ep.frames.iter().map(|f| f.action.clone()).collect(),
            )
        })
        .collect()
}

/// What the reader should give for a recording: the logged values as f32.
fn expected(r: &Recorded) -> Rows {
    let f = |rows: &[Vec<f64>]| -> Vec<Vec<f32>> {
        rows.iter()
            .map(|r| r.iter().map(|&v| v as f32).collect())
            .collect()
    };
    (r.instruction.clone(), f(&r.state), f(&r.action))
}

fn serve_args<'a>(dir: &'a Path, extra: &[&'a str]) -> Vec<String> {
    let mut v: Vec<String> = [
        "--ingest-only",
        "--dataset",
        dir.join("dataset").to_str().unwrap(),
        "--tokens",
        dir.join("tokens.toml").to_str().unwrap(),
        "--bind",
        "127.0.0.1:0",
        "--fps",
        "20",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

fn start(dir: &Path, extra: &[&str], env: &[(&str, &str)]) -> Server {
    let args = serve_args(dir, extra);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    Server::start(&args, env)
}

#[test]
fn uploads_duplicates_auth_bad_input_and_closing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_tokens(&d.join("tokens.toml"), &[("r1", "tok-1"), ("r2", "tok-2")]);
    let server = start(d, &["--episodes-per-task", "2"], &[]);
    let (a, base) = (agent(), server.base.clone());
    let spool = d.join("dataset.ingest");

    let drawer = "Open the drawer.";
    let towel = "Fold the towel.";
    let e1 = record(d, drawer, 0.0, 30, &STATE);
    let e2 = record(d, drawer, 1.0, 25, &STATE);
    let e3 = record(d, drawer, 2.0, 20, &STATE);
    let e4 = record(d, towel, 3.0, 22, &STATE);

    // 401: no token, a wrong one. Nothing on disk.
    let (code, body) = upload(&a, &base, None, &e1.bytes);
    assert_eq!(code, 401, "{body}");
    let (code, body) = upload(&a, &base, Some("tok-3"), &e1.bytes);
    assert_eq!(code, 401, "{body}");
    assert!(files_under(&spool).is_empty(), "{:?}", files_under(&spool));
    assert!(!d.join("dataset").exists());

    // Accepted: 201 with the content's SHA-256 as id; the same bytes again (another robot,
    // even) are the same episode: 200, the same id, nothing new.
    let (code, body) = upload(&a, &base, Some("tok-1"), &e1.bytes);
    assert_eq!(code, 201, "{body}");
    let id1 = sha256sum(&e1.bytes);
    assert_eq!(body["id"], id1.as_str());
    assert_eq!(body["task"], drawer);
    assert_eq!(body["duplicate"], false);
    let (code, body) = upload(&a, &base, Some("tok-2"), &e1.bytes);
    assert_eq!(code, 200, "{body}");
    assert_eq!(body["id"], id1.as_str());
    assert_eq!(body["duplicate"], true);
    assert_eq!(wait_appended(&a, &base, "tok-1", &id1), 0);

    // Bad uploads: 4xx naming the problem.
    let truncated = &e2.bytes[..e2.bytes.len() / 2];
    let (code, body) = upload(&a, &base, Some("tok-1"), truncated);
    assert_eq!(code, 422, "{body}");
    let msg = body["error"].as_str().unwrap();
    assert!(msg.contains("not a readable MCAP file"), "{msg}");
    assert!(msg.contains(&sha256sum(truncated)), "{msg}");
    let mut nan = record(d, drawer, 4.0, 10, &STATE);
    {
        // Re-record with a NaN in the state at step 3.
        let path = d.join("nan.mcap");
        let mut log = McapLog::create(&path).unwrap();
        for k in 0..10u64 {
            let mut st = nan.state[k as usize].clone();
            if k == 3 {
                st[1] = f64::NAN;
            }
            for (topic, names, pos) in [
                ("/joint_states", &STATE[..], st),
                (
                    "/joint_command",
                    &ACTION[..],
                    nan.action[k as usize].clone(),
                ),
            ] {
                log.send(&JointCommand {
                    topic: topic.into(),
                    stamp_ns: T0 + k * PERIOD_NS,
                    names: names.iter().map(|n| n.to_string()).collect(),
                    positions: pos,
                })
                .unwrap();
            }
        }
        log.write_metadata(
            "task",
            BTreeMap::from([("instruction".to_string(), drawer.to_string())]),
        )
        .unwrap();
        log.finish().unwrap();
        nan.bytes = std::fs::read(&path).unwrap();
    }
    let (code, body) = upload(&a, &base, Some("tok-1"), &nan.bytes);
    assert_eq!(code, 422, "{body}");
    let msg = body["error"].as_str().unwrap();
    assert!(
        msg.contains("/joint_states") && msg.contains("position[1] (j2)") && msg.contains("NaN"),
        "{msg}"
    );
    let wide = record(d, drawer, 5.0, 10, &["j1", "j2", "j3"]);
    let (code, body) = upload(&a, &base, Some("tok-1"), &wide.bytes);
    assert_eq!(code, 422, "{body}");
    let msg = body["error"].as_str().unwrap();
    assert!(
        msg.contains("wrong dimension") && msg.contains("3 values"),
        "{msg}"
    );
    let other = record(d, drawer, 6.0, 10, &["j1", "elbow"]);
    let (code, body) = upload(&a, &base, Some("tok-1"), &other.bytes);
    assert_eq!(code, 422, "{body}");
    let msg = body["error"].as_str().unwrap();
    assert!(
        msg.contains("embodiment mismatch") && msg.contains("`elbow`"),
        "{msg}"
    );
    let (code, body) = upload(&a, &base, Some("tok-1"), &unknown_schema());
    assert_eq!(code, 422, "{body}");
    let msg = body["error"].as_str().unwrap();
    assert!(msg.contains("geometry_msgs/msg/Twist"), "{msg}");
    let (code, _) = upload(&a, &base, Some("tok-1"), b"");
    assert_eq!(code, 400);

    // The second drawer episode completes the task (--episodes-per-task 2); a third is refused.
    let (code, body) = upload(&a, &base, Some("tok-2"), &e2.bytes);
    assert_eq!(code, 201, "{body}");
    let id2 = body["id"].as_str().unwrap().to_string();
    let (code, body) = upload(&a, &base, Some("tok-2"), &e3.bytes);
    assert_eq!(code, 409, "{body}");
    assert!(
        body["error"].as_str().unwrap().contains("is complete"),
        "{body}"
    );
    // A duplicate of an accepted one is still absorbed, not refused.
    assert_eq!(upload(&a, &base, Some("tok-2"), &e2.bytes).0, 200);
    assert_eq!(wait_appended(&a, &base, "tok-1", &id2), 1);

    // A second task, closed by request with the end of the stream.
    let (code, body) = upload(&a, &base, Some("tok-1"), &e4.bytes);
    assert_eq!(code, 201, "{body}");
    let id4 = body["id"].as_str().unwrap().to_string();
    let mut resp = a
        .post(format!("{base}/v1/tasks/close"))
        .header("Authorization", format!("Bearer {OPS}"))
        .send(format!("{{\"tasks\": [\"{towel}\"], \"end\": true}}").as_bytes())
        .unwrap();
    assert_eq!(resp.status().as_u16(), 200);
    let record_json: serde_json::Value =
        serde_json::from_str(&resp.body_mut().read_to_string().unwrap()).unwrap();
    assert_eq!(record_json["closed"], serde_json::json!([drawer, towel]));
    assert_eq!(record_json["ended"], true);
    assert_eq!(wait_appended(&a, &base, "tok-1", &id4), 2);
    // Closing an unknown task names it.
    let mut resp = a
        .post(format!("{base}/v1/tasks/close"))
        .header("Authorization", format!("Bearer {OPS}"))
        .send(&b"{\"tasks\": [\"Juggle.\"]}"[..])
        .unwrap();
    assert_eq!(resp.status().as_u16(), 404);
    assert!(
        resp.body_mut()
            .read_to_string()
            .unwrap()
            .contains("`Juggle.`")
    );

    let (code, status) = get(&a, &base, OPS, "/v1/status");
    assert_eq!(code, 200);
    assert_eq!(status["dataset_episodes"], 3, "{status}");
    assert_eq!(status["robots"]["r1"]["episodes"], 2, "{status}");
    assert_eq!(status["robots"]["r2"]["episodes"], 1, "{status}");
    assert_eq!(status["robots"]["r2"]["duplicates"], 2, "{status}");
    assert_eq!(
        status["robots"]["r1"]["bytes"],
        (e1.bytes.len() + e4.bytes.len()) as u64
    );
    assert_eq!(status["robots"]["r1"]["rejected"], 6, "{status}");
    assert_eq!(status["tasks"][0]["instruction"], drawer);
    assert_eq!(status["tasks"][0]["episodes"], 2);
    assert_eq!(status["tasks"][0]["state"], "closed");
    assert_eq!(status["tasks"][1]["state"], "closed");
    assert_eq!(status["ended"], true);
    server.stop();

    // The dataset: exactly the three accepted episodes, values as the robots recorded them;
    // the closing record `stellar run --follow` reads; nothing left in the spool.
    let got = read_dataset(&d.join("dataset"));
    assert_eq!(got, vec![expected(&e1), expected(&e2), expected(&e4)]);
    let rec = stellar_ingest::StreamRecord::load(&d.join("dataset")).unwrap();
    assert_eq!(rec.closed, [drawer, towel]);
    assert!(rec.ended);
    assert!(files_under(&spool).is_empty(), "{:?}", files_under(&spool));
    // `stellar close` still works on the dataset once the service is gone.
    let out = Command::new(env!("CARGO_BIN_EXE_stellar"))
        .args([
            "close",
            "--dataset",
            d.join("dataset").to_str().unwrap(),
            "--end",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_crash_after_the_acknowledgement_loses_nothing_and_duplicates_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_tokens(&d.join("tokens.toml"), &[("r1", "tok-1")]);
    let task = "Open the drawer.";
    let e1 = record(d, task, 0.5, 20, &STATE);
    let e2 = record(d, task, 1.5, 21, &STATE);
    let e3 = record(d, task, 2.5, 22, &STATE);
    let spool = d.join("dataset.ingest");

    // 1. The process aborts in the writer, after the upload is spooled, before it is appended
    //    (whether the acknowledgement got out first is a race: both must end well).
    let server = start(d, &[], &[("STELLAR_CRASH_AT", "ingest-before-append")]);
    let a = agent();
    let mut req = a.post(format!("{}/v1/episodes", server.base));
    req = req.header("Authorization", "Bearer tok-1");
    let acked = matches!(req.send(&e1.bytes[..]), Ok(r) if r.status().as_u16() == 201);
    let mut child = server.child;
    assert!(!wait_exit(&mut child, Duration::from_secs(30)).success());
    let id1 = sha256sum(&e1.bytes);
    assert!(
        spool.join(format!("{id1}.mcap")).exists(),
        "acknowledged={acked}"
    );
    assert!(!d.join("dataset").join("meta").exists());

    // 2. Restart: the spooled upload is appended (recovery); the retry after a lost (or any)
    //    acknowledgement is absorbed.
    let server = start(d, &[], &[]);
    assert!(
        server
            .first_line()
            .contains("1 spooled upload(s) recovered"),
        "{}",
        server.first_line()
    );
    let base = server.base.clone();
    assert_eq!(wait_appended(&a, &base, "tok-1", &id1), 0);
    let (code, body) = upload(&a, &base, Some("tok-1"), &e1.bytes);
    assert_eq!(code, 200, "{body}");
    assert_eq!(body["duplicate"], true);

    // 3. SIGKILL right after an acknowledgement.
    let (code, body) = upload(&a, &base, Some("tok-1"), &e2.bytes);
    assert_eq!(code, 201, "{body}");
    server.kill();
    let id2 = sha256sum(&e2.bytes);

    // 4. Restart: the acknowledged episode is there once; retries are absorbed; new uploads go on.
    let server = start(d, &[], &[]);
    let base = server.base.clone();
    let i2 = wait_appended(&a, &base, "tok-1", &id2);
    assert_eq!(i2, 1);
    assert_eq!(upload(&a, &base, Some("tok-1"), &e2.bytes).0, 200);
    assert_eq!(upload(&a, &base, Some("tok-1"), &e1.bytes).0, 200);
    let (code, body) = upload(&a, &base, Some("tok-1"), &e3.bytes);
    assert_eq!(code, 201, "{body}");
    let id3 = body["id"].as_str().unwrap().to_string();
    assert_eq!(wait_appended(&a, &base, "tok-1", &id3), 2);
    server.stop();

    let got = read_dataset(&d.join("dataset"));
    assert_eq!(got, vec![expected(&e1), expected(&e2), expected(&e3)]);
    let ledger = stellar_ingest::Ledger::load(&d.join("dataset")).unwrap();
    let ids: Vec<&str> = ledger.episodes.iter().map(|e| e.id.as_str()).collect();
    assert_eq!(ids, [id1.as_str(), id2.as_str(), id3.as_str()]);
}

#[test]
fn https_with_a_self_signed_certificate_and_plain_http_refused_off_loopback() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_tokens(&d.join("tokens.toml"), &[("r1", "tok-1")]);
    let cert = rcgen::generate_simple_self_signed(vec!["127.0.0.1".to_string()]).unwrap();
    std::fs::write(d.join("cert.pem"), cert.cert.pem()).unwrap();
    std::fs::write(d.join("key.pem"), cert.signing_key.serialize_pem()).unwrap();
    let (c, k) = (d.join("cert.pem"), d.join("key.pem"));
    let server = start(
        d,
        &[
            "--tls-cert",
            c.to_str().unwrap(),
            "--tls-key",
            k.to_str().unwrap(),
        ],
        &[],
    );
    assert!(server.base.starts_with("https://"), "{}", server.base);
    let root = ureq::tls::Certificate::from_der(cert.cert.der()).to_owned();
    let a: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .tls_config(
            ureq::tls::TlsConfig::builder()
                .root_certs(ureq::tls::RootCerts::Specific(Arc::new(vec![root])))
                .build(),
        )
        .build()
        .into();
    let e1 = record(d, "Open the drawer.", 0.0, 15, &STATE);
    let (code, body) = upload(&a, &server.base, Some("tok-1"), &e1.bytes);
    assert_eq!(code, 201, "{body}");
    wait_appended(&a, &server.base, "tok-1", body["id"].as_str().unwrap());
    // A client that does not trust the certificate gets no connection.
    assert!(
        agent()
            .get(format!("{}/v1/status", server.base))
            .call()
            .is_err()
    );
    server.stop();
    assert_eq!(read_dataset(&d.join("dataset")), vec![expected(&e1)]);

    // Without TLS, a non-loopback address is refused before anything starts.
    let mut args = serve_args(d, &[]);
    let at = args.iter().position(|a| a == "127.0.0.1:0").unwrap();
    args[at] = "0.0.0.0:0".into();
    let out = Command::new(env!("CARGO_BIN_EXE_stellar"))
        .arg("serve")
        .args(&args)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--bind") && err.contains("not a loopback address"),
        "{err}"
    );
}

#[test]
fn concurrent_identical_and_different_uploads() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_tokens(&d.join("tokens.toml"), &[("r1", "tok-1"), ("r2", "tok-2")]);
    let server = start(d, &[], &[]);
    let base = server.base.clone();
    // Two tasks interleaved; one recording sent by 6 clients at once.
    let same = Arc::new(record(d, "Open the drawer.", 0.0, 20, &STATE));
    let others: Vec<Arc<Recorded>> = (1..=6)
        .map(|i| {
            let task = if i % 2 == 0 {
                "Open the drawer."
            } else {
                "Fold the towel."
            };
            Arc::new(record(d, task, f64::from(i), 15 + i as usize, &STATE))
        })
        .collect();
    let mut threads = Vec::new();
    for (i, other) in others.iter().enumerate() {
        for rec in [Arc::clone(&same), Arc::clone(other)] {
            let base = base.clone();
            let token = if i % 2 == 0 { "tok-1" } else { "tok-2" };
            threads.push(std::thread::spawn(move || {
                let (code, body) = upload(&agent(), &base, Some(token), &rec.bytes);
                (code, body["id"].as_str().unwrap().to_string())
            }));
        }
    }
    let results: Vec<(u16, String)> = threads.into_iter().map(|t| t.join().unwrap()).collect();
    let same_id = sha256sum(&same.bytes);
    let same_codes: Vec<u16> = results
        .iter()
        .filter(|(_, id)| *id == same_id)
        .map(|(c, _)| *c)
        .collect();
    assert_eq!(same_codes.len(), 6);
    assert_eq!(
        same_codes.iter().filter(|&&c| c == 201).count(),
        1,
        "{same_codes:?}"
    );
    assert_eq!(
        same_codes.iter().filter(|&&c| c == 200).count(),
        5,
        "{same_codes:?}"
    );
    for r in &others {
        let id = sha256sum(&r.bytes);
        assert!(results.contains(&(201, id.clone())), "{results:?}");
        wait_appended(&agent(), &base, "tok-1", &id);
    }
    wait_appended(&agent(), &base, "tok-1", &same_id);
    server.stop();
    let mut got = read_dataset(&d.join("dataset"));
    let mut want: Vec<_> = std::iter::once(expected(&same))
        .chain(others.iter().map(|r| expected(r)))
        .collect();
    assert_eq!(got.len(), 7);
    got.sort_by(|a, b| a.1.len().cmp(&b.1.len()).then(a.0.cmp(&b.0)));
    want.sort_by(|a, b| a.1.len().cmp(&b.1.len()).then(a.0.cmp(&b.0)));
    assert_eq!(got, want);
}

/// A recording with the given stamps (ns) on both topics, through the robot sink's MCAP log;
/// `meta` goes into the `task` record beside the instruction.
fn record_at(
    dir: &Path,
    name: &str,
    instruction: &str,
    stamps: &[u64],
    meta: &[(&str, &str)],
) -> Vec<u8> {
    let path = dir.join(name);
    let mut log = McapLog::create(&path).unwrap();
    for (k, &stamp_ns) in stamps.iter().enumerate() {
        for (topic, names) in [
            ("/joint_states", &STATE[..]),
            ("/joint_command", &ACTION[..]),
        ] {
            log.send(&JointCommand {
                topic: topic.into(),
                stamp_ns,
                names: names.iter().map(|n| n.to_string()).collect(),
                positions: vec![k as f64 * 0.01; names.len()],
            })
            .unwrap();
        }
    }
    let mut task = BTreeMap::from([("instruction".to_string(), instruction.to_string())]);
    for (k, v) in meta {
        task.insert(k.to_string(), v.to_string());
    }
    log.write_metadata("task", task).unwrap();
    log.finish().unwrap();
    std::fs::read(&path).unwrap()
}

#[test]
fn abusive_uploads_and_clients_are_refused_and_the_service_stays_up() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_tokens(&d.join("tokens.toml"), &[("r1", "tok-1"), ("r2", "tok-2")]);
    let server = start(d, &[], &[]);
    let (a, base) = (agent(), server.base.clone());
    let good = |n: usize| {
        let stamps: Vec<u64> = (0..20 + n as u64).map(|k| T0 + k * PERIOD_NS).collect();
        record_at(
            d,
            &format!("good-{n}.mcap"),
            "Open the drawer.",
            &stamps,
            &[],
        )
    };
    let still_up = |n: usize| {
        let (code, body) = upload(&a, &base, Some("tok-2"), &good(n));
        assert_eq!(code, 201, "{body}");
        body["id"].as_str().unwrap().to_string()
    };

    // The clock jump: each topic's first sample at 1970, the rest now. It made the
    // resampler ask for a 408 GB grid and killed the process; now a 422 naming the limit.
    let mut stamps = vec![0];
    stamps.extend((0..300).map(|k| T0 + k * PERIOD_NS));
    let jump = record_at(d, "jump.mcap", "Open the drawer.", &stamps, &[]);
    assert!(jump.len() < 40_000, "{} bytes", jump.len());
    let (code, body) = upload(&a, &base, Some("tok-1"), &jump);
    assert_eq!(code, 422, "{body}");
    let msg = body["error"].as_str().unwrap();
    assert!(
        msg.contains("max_gap_ns") && msg.contains("/joint_"),
        "{msg}"
    );
    still_up(0);

    // 40 samples spread over an hour (108,001 interpolated frames at 30 Hz): a 422.
    let stamps: Vec<u64> = (0..40).map(|k| T0 + k * 90_000_000_000).collect();
    let sparse = record_at(d, "sparse.mcap", "Open the drawer.", &stamps, &[]);
    let (code, body) = upload(&a, &base, Some("tok-1"), &sparse);
    assert_eq!(code, 422, "{body}");
    assert!(
        body["error"].as_str().unwrap().contains("max_gap_ns"),
        "{body}"
    );

    // A 100,000-character task.
    let stamps: Vec<u64> = (0..20).map(|k| T0 + k * PERIOD_NS).collect();
    let long = record_at(d, "long.mcap", &"a".repeat(100_000), &stamps, &[]);
    let (code, body) = upload(&a, &base, Some("tok-1"), &long);
    assert_eq!(code, 422, "{body}");
    assert!(
        body["error"]
            .as_str()
            .unwrap()
            .contains("max_instruction_chars"),
        "{body}"
    );
    let id1 = still_up(1);

    // A robot ending the stream: 403, and new tasks still come in.
    let resp = a
        .post(format!("{base}/v1/tasks/close"))
        .header("Authorization", "Bearer tok-1")
        .send(&b"{\"end\": true}"[..])
        .unwrap();
    assert_eq!(resp.status().as_u16(), 403);
    let stamps: Vec<u64> = (0..25).map(|k| T0 + k * PERIOD_NS).collect();
    let towel = record_at(d, "towel.mcap", "Fold the towel.", &stamps, &[]);
    let (code, body) = upload(&a, &base, Some("tok-1"), &towel);
    assert_eq!(code, 201, "{body}");

    // A spoofed robot in the metadata: the episode is r1's, its source the service's.
    let stamps: Vec<u64> = (0..26).map(|k| T0 + k * PERIOD_NS).collect();
    let spoof = record_at(
        d,
        "spoof.mcap",
        "Fold the towel.",
        &stamps,
        &[("robot", "r2"), ("source", "/elsewhere")],
    );
    let (code, body) = upload(&a, &base, Some("tok-1"), &spoof);
    assert_eq!(code, 201, "{body}");
    let spoof_id = body["id"].as_str().unwrap().to_string();
    let spoof_index = wait_appended(&a, &base, "tok-1", &spoof_id);
    wait_appended(&a, &base, "tok-1", &id1);

    // The tokens file deleted: every token is refused (and said so in the log) until it is
    // back; the service keeps answering.
    let tokens = d.join("tokens.toml");
    let saved = std::fs::read(&tokens).unwrap();
    std::fs::remove_file(&tokens).unwrap();
    for token in ["tok-1", OPS] {
        let (code, _) = get(&a, &base, token, "/v1/status");
        assert_eq!(code, 401, "{token}");
    }
    std::fs::write(&tokens, &saved).unwrap();
    let (code, status) = get(&a, &base, OPS, "/v1/status");
    assert_eq!(code, 200, "{status}");
    // A robot reads its own counters only.
    let (_, own) = get(&a, &base, "tok-1", "/v1/status");
    assert_eq!(
        own["robots"]
            .as_object()
            .unwrap()
            .keys()
            .collect::<Vec<_>>(),
        ["r1"],
        "{own}"
    );
    assert_eq!(status["robots"]["r1"]["rejected"], 3, "{status}");
    assert_eq!(status["ended"], false, "{status}");
    // The operator ends it.
    let resp = a
        .post(format!("{base}/v1/tasks/close"))
        .header("Authorization", format!("bearer {OPS}"))
        .send(&b"{\"end\": true}"[..])
        .unwrap();
    assert_eq!(resp.status().as_u16(), 200);

    // Every refusal is in the log with who sent it, the reason and the size.
    assert_eq!(
        server
            .logged(&[
                "refused 422 from robot r1",
                &format!("(size {})", jump.len()),
                "max_gap_ns"
            ])
            .len(),
        1,
        "{:?}",
        server.log.lock().unwrap()
    );
    assert_eq!(
        server
            .logged(&["refused 403 from robot r1", "operator"])
            .len(),
        1
    );
    assert_eq!(server.logged(&["refused 401 from -"]).len(), 2);
    assert_eq!(server.logged(&["tokens file", "cannot be read"]).len(), 1);
    assert_eq!(
        server
            .logged(&["claims", "task.robot", "task.source"])
            .len(),
        1
    );
    server.stop();

    let ds = LeRobotDataset::open(d.join("dataset")).unwrap();
    let meta = &ds.episodes()[spoof_index].metadata;
    assert_eq!(meta["robot"], "r1", "{meta:?}");
    assert_eq!(meta["source"], format!("stellar-ingest upload {spoof_id}"));
    assert!(
        !serde_json::to_string(meta).unwrap().contains("/elsewhere"),
        "{meta:?}"
    );
    // Only the good uploads are in the dataset.
    assert_eq!(ds.episodes().len(), 4);
}

/// A robot past its rate is a 429 with `Retry-After`; `fleet::Uploader` waits as told and gets
/// in, as it does through a 503 (the service's only upload slot held by a slow body), while it
/// gives up at once on a 422 or a 401 and after `max_attempts`. The other robot is never
/// throttled by the first one's rate.
#[test]
fn the_uploader_waits_out_429s_and_503s_and_gives_up_on_other_refusals() {
    use std::io::Write;
    use stellar::fleet::Uploader;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_tokens(&d.join("tokens.toml"), &[("r1", "tok-1"), ("r2", "tok-2")]);
    let server = start(
        d,
        &[
            "--robot-uploads-per-minute",
            "60",
            "--robot-upload-burst",
            "2",
            "--max-concurrent-uploads",
            "1",
        ],
        &[],
    );
    let base = server.base.clone();
    let recs: Vec<Recorded> = (0..7)
        .map(|i| record(d, "Open the drawer.", f64::from(i), 10, &STATE))
        .collect();

    // Raw requests: the burst of 2, then a 429 saying when to come back (1 s at 1 a second).
    let a = agent();
    for r in &recs[..2] {
        assert_eq!(upload(&a, &base, Some("tok-1"), &r.bytes).0, 201);
    }
    let mut resp = a
        .post(format!("{base}/v1/episodes"))
        .header("Authorization", "Bearer tok-1")
        .send(&recs[2].bytes[..])
        .unwrap();
    assert_eq!(resp.status().as_u16(), 429);
    let wait: u64 = resp.headers()["retry-after"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!((1..=2).contains(&wait), "Retry-After {wait}");
    let text = resp.body_mut().read_to_string().unwrap();
    assert!(text.contains("robot_uploads_per_minute"), "{text}");
    // r2 has a bucket of its own.
    assert_eq!(upload(&a, &base, Some("tok-2"), &recs[6].bytes).0, 201);

    // The uploader, throttled, waits and is taken: three more at 1 a second.
    let robot = Uploader::new(&base, "tok-1", None).unwrap();
    let started = Instant::now();
    let mut attempts = 0;
    for r in &recs[2..5] {
        let up = robot.upload(&r.bytes).unwrap();
        assert_eq!(up.id, sha256sum(&r.bytes));
        assert!(!up.duplicate);
        attempts += up.attempts;
    }
    assert!(
        attempts > 3,
        "no upload was throttled ({attempts} attempts)"
    );
    assert!(
        started.elapsed() >= Duration::from_millis(1500),
        "{:?}",
        started.elapsed()
    );
    // Bounded: one attempt allowed, throttled, it gives up saying so.
    let mut impatient = Uploader::new(&base, "tok-1", None).unwrap();
    impatient.max_attempts = 1;
    let err = impatient.upload(&recs[5].bytes).unwrap_err().to_string();
    assert!(
        err.contains("after 1 attempts") && err.contains("429"),
        "{err}"
    );
    std::thread::sleep(Duration::from_secs(2));

    // A 503: a slow body holds the only upload slot; the uploader retries until it is free.
    let addr = base.trim_start_matches("http://").to_string();
    let mut slow = std::net::TcpStream::connect(&addr).unwrap();
    slow.write_all(
        b"POST /v1/episodes HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer tok-2\r\nContent-Length: 1000\r\n\r\n",
    )
    .unwrap();
    slow.write_all(&[0; 10]).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let bytes = recs[5].bytes.clone();
    let b = base.clone();
    let waiting =
        std::thread::spawn(move || Uploader::new(&b, "tok-1", None).unwrap().upload(&bytes));
    std::thread::sleep(Duration::from_millis(1500));
    slow.write_all(&[0; 990]).unwrap(); // no MCAP: a 422, and the slot is free
    let up = waiting.join().unwrap().unwrap();
    assert!(up.attempts >= 2, "{up:?}");
    assert!(
        !server
            .logged(&["refused 503", "max_concurrent_uploads"])
            .is_empty()
    );

    // Refusals that another try cannot change: at once, one attempt.
    let started = Instant::now();
    let err = robot.upload(b"not an mcap").unwrap_err().to_string();
    assert!(err.contains("refused (422)"), "{err}");
    let stranger = Uploader::new(&base, "tok-x", None).unwrap();
    let err = stranger.upload(&recs[0].bytes).unwrap_err().to_string();
    assert!(err.contains("refused (401)"), "{err}");
    assert!(started.elapsed() < Duration::from_secs(2));

    // The throttled requests are counted, apart from the rejected ones.
    let (_, st) = get(&a, &base, OPS, "/v1/status");
    assert!(
        st["robots"]["r1"]["throttled"].as_u64().unwrap() >= 2,
        "{st}"
    );
    assert_eq!(st["robots"]["r2"]["throttled"], 0, "{st}");
    assert!(
        server
            .logged(&["refused 429", "robot r1", "robot_uploads_per_minute"])
            .len()
            >= 2
    );
    server.stop();
    assert_eq!(read_dataset(&d.join("dataset")).len(), 7);
}
