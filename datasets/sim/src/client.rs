//! The Rust side of the environment server: spawns the Python process, speaks the protocol
//! with timeouts, and implements [`stellar_data::Environment`].

use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use stellar_data::{
    EnvSpec, Environment, EpisodeStart, Frame, Image, Observation, ResetRequest, StepOutcome, Task,
};

use crate::error::{Error, Result};
use crate::locate::{default_libero_python, default_python, default_script, ensure_shipped};
use crate::protocol::{Message, PROTOCOL_VERSION, read_message, write_message};

/// Lines of server stderr kept for error messages.
const STDERR_LINES: usize = 40;

/// How to start the server and what to render.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Python interpreter.
    pub python: PathBuf,
    /// Server script (`python/stellar_sim_server.py`).
    pub script: PathBuf,
    /// Backend name (`metaworld`, `libero`).
    pub backend: String,
    /// Cameras to render; empty for state only.
    pub cameras: Vec<String>,
    /// Image height and width.
    pub image_size: [usize; 2],
    /// Time allowed for start-up (imports, first environment).
    pub startup_timeout: Duration,
    /// Time allowed per request (an expert rollout is one request).
    pub request_timeout: Duration,
}

impl SimConfig {
    /// Meta-World with the `corner2` and `behindGripper` cameras at 64x64.
    pub fn metaworld() -> Self {
        Self {
            python: default_python(),
            script: default_script(),
            backend: "metaworld".into(),
            cameras: vec!["corner2".into(), "behindGripper".into()],
            image_size: [64, 64],
            startup_timeout: Duration::from_secs(180),
            request_timeout: Duration::from_secs(120),
        }
    }

    /// LIBERO with its two cameras as LeRobot's LIBERO datasets name them (`image`, the
    /// agentview, and `wrist_image`) at LIBERO's 128x128, run by the Python of its own
    /// environment ([`default_libero_python`]).
    pub fn libero() -> Self {
        Self {
            python: default_libero_python(),
            script: default_script(),
            backend: "libero".into(),
            cameras: vec!["image".into(), "wrist_image".into()],
            image_size: [128, 128],
            // Importing robosuite and LIBERO takes a few seconds; a task's first reset
            // builds its scene (about 10 s on 2 cores).
            startup_timeout: Duration::from_secs(180),
            request_timeout: Duration::from_secs(120),
        }
    }

    /// The same, without rendering.
    pub fn state_only(mut self) -> Self {
        self.cameras.clear();
        self
    }
}

/// One scripted-expert demonstration as returned by the server.
#[derive(Clone, Debug)]
pub struct ExpertRollout {
    /// Frames: the observation before each action, and that action.
    pub frames: Vec<Frame>,
    /// Whether the expert reached success.
    pub success: bool,
    /// Reward after each action.
    pub rewards: Vec<f32>,
    /// Observation after the last action.
    pub final_observation: Observation,
}

/// A running environment server.
pub struct SimClient {
    child: Child,
    stdin: Option<ChildStdin>,
    replies: Receiver<std::io::Result<Option<Message>>>,
    stderr: Arc<Mutex<VecDeque<String>>>,
    /// The thread reading the server's stderr (finished once the server closed it).
    stderr_reader: std::thread::JoinHandle<()>,
    next_id: u64,
    spec: EnvSpec,
    timeout: Duration,
    closed: bool,
}

impl SimClient {
    /// Starts the server, checks the protocol version and configures rendering.
    pub fn spawn(cfg: &SimConfig) -> Result<Self> {
        // The server this binary ships is written to the cache at its first use.
        ensure_shipped(&cfg.script).map_err(|source| Error::ShippedServer {
            dir: cfg.script.parent().map(PathBuf::from).unwrap_or_default(),
            source,
        })?;
        if !cfg.script.is_file() {
            return Err(Error::ScriptMissing(cfg.script.clone()));
        }
        // A path (not a bare name looked up on the PATH) that is not there: say which
        // environment to create instead of a bare "No such file".
        if cfg.python.components().count() > 1 && !cfg.python.exists() {
            return Err(Error::PythonMissing {
                python: cfg.python.clone(),
                backend: cfg.backend.clone(),
            });
        }
        let mut cmd = Command::new(&cfg.python);
        cmd.arg(&cfg.script)
            .arg("--backend")
            .arg(&cfg.backend)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .env("PYTHONUNBUFFERED", "1");
        if std::env::var_os("MUJOCO_GL").is_none() {
            cmd.env("MUJOCO_GL", "egl");
        }
        let spawn_err = |source| Error::Spawn {
            python: cfg.python.clone(),
            script: cfg.script.clone(),
            source,
        };
        let mut child = cmd.spawn().map_err(spawn_err)?;
        let missing = || spawn_err(std::io::Error::other("child pipes missing"));
        let stdin = child.stdin.take().ok_or_else(missing)?;
        let stdout = child.stdout.take().ok_or_else(missing)?;
        let stderr_pipe = child.stderr.take().ok_or_else(missing)?;

        // Replies are read on a thread so every wait can time out instead of hanging.
        let (tx, replies) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut r = BufReader::new(stdout);
            loop {
                let m = read_message(&mut r);
                let stop = !matches!(m, Ok(Some(_)));
                if tx.send(m).is_err() || stop {
                    break;
                }
            }
        });
        let stderr = Arc::new(Mutex::new(VecDeque::new()));
        let sink = stderr.clone();
        let stderr_reader = std::thread::spawn(move || {
            for line in BufReader::new(stderr_pipe).lines() {
                let Ok(line) = line else { break };
                if let Ok(mut q) = sink.lock() {
                    if q.len() == STDERR_LINES {
                        q.pop_front();
                    }
                    q.push_back(line);
                }
            }
        });
        let mut client = Self {
            child,
            stdin: Some(stdin),
            replies,
            stderr,
            stderr_reader,
            next_id: 0,
            spec: EnvSpec {
                backend: cfg.backend.clone(),
                backend_version: String::new(),
                tasks: Vec::new(),
                state_dim: 0,
                action_dim: 0,
                cameras: Vec::new(),
                image_size: cfg.image_size,
                max_steps: 0,
                fps: 0.0,
            },
            timeout: cfg.request_timeout,
            closed: false,
        };
        let hello = client.request_with(
            "hello",
            json!({"protocol": PROTOCOL_VERSION}),
            cfg.startup_timeout,
        )?;
        client.spec = parse_hello(&hello.header, cfg)?;
        client.request(
            "configure",
            json!({"cameras": cfg.cameras, "image_size": cfg.image_size}),
        )?;
        Ok(client)
    }

    /// Changes the time allowed per request from now on.
    pub fn set_request_timeout(&mut self, timeout: Duration) {
        self.timeout = timeout;
    }

    /// Process id of the server (for diagnostics).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The last lines the server wrote to stderr, or a line saying it wrote none (so an error
    /// never ends in nothing).
    fn stderr_tail(&self) -> String {
        let tail = self
            .stderr
            .lock()
            .map(|q| q.iter().cloned().collect::<Vec<_>>().join("\n"))
            .unwrap_or_default();
        if tail.trim().is_empty() {
            "(the server wrote nothing to stderr)".into()
        } else {
            tail
        }
    }

    fn exit_status(&mut self, within: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + within;
        loop {
            match self.child.try_wait() {
                Ok(Some(s)) => return Some(s),
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                _ => return None,
            }
        }
    }

    fn exited(&mut self, op: &str) -> Error {
        self.closed = true;
        let status = self.exit_status(Duration::from_secs(2)).map_or_else(
            || "still running, stdout closed".to_string(),
            |s| s.to_string(),
        );
        // Let the stderr thread drain the last lines of a traceback: it ends when the exited
        // server's stderr closes (a loaded machine may take a while to schedule it).
        let deadline = Instant::now() + Duration::from_secs(2);
        while !self.stderr_reader.is_finished() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        Error::Exited {
            op: op.into(),
            status,
            stderr: self.stderr_tail(),
        }
    }

    /// Sends one request and waits (up to the request timeout) for its reply.
    pub fn request(&mut self, op: &str, args: Value) -> Result<Message> {
        let t = self.timeout;
        self.request_with(op, args, t)
    }

    fn request_with(&mut self, op: &str, mut args: Value, timeout: Duration) -> Result<Message> {
        if self.closed {
            return Err(Error::Closed);
        }
        self.next_id += 1;
        let id = self.next_id;
        if let Value::Object(m) = &mut args {
            m.insert("id".into(), json!(id));
            m.insert("op".into(), json!(op));
        }
        let sent = match self.stdin.as_mut() {
            Some(w) => write_message(w, &args, &[]),
            None => return Err(Error::Closed),
        };
        if let Err(source) = sent {
            if self.exit_status(Duration::from_millis(500)).is_some() {
                return Err(self.exited(op));
            }
            return Err(Error::Send {
                op: op.into(),
                source,
                stderr: self.stderr_tail(),
            });
        }
        match self.replies.recv_timeout(timeout) {
            Ok(Ok(Some(m))) => {
                if m.header.get("id").and_then(|v| v.as_u64()) != Some(id) {
                    return Err(Error::Protocol {
                        op: op.into(),
                        message: format!("reply id {:?}, expected {id}", m.header.get("id")),
                    });
                }
                if m.header.get("ok").and_then(|v| v.as_bool()) == Some(true) {
                    Ok(m)
                } else {
                    let e = &m.header["error"];
                    Err(Error::Server {
                        op: op.into(),
                        kind: e["kind"].as_str().unwrap_or("unknown").into(),
                        message: e["message"].as_str().unwrap_or("no message").into(),
                    })
                }
            }
            Ok(Ok(None)) | Err(RecvTimeoutError::Disconnected) => Err(self.exited(op)),
            Ok(Err(e)) => {
                // A broken frame leaves the stream unsynchronised: stop the server.
                self.kill();
                Err(Error::Protocol {
                    op: op.into(),
                    message: format!("unreadable reply: {e}"),
                })
            }
            Err(RecvTimeoutError::Timeout) => {
                // The server's state is unknown after a missed deadline: stop it.
                self.kill();
                Err(Error::Timeout {
                    op: op.into(),
                    seconds: timeout.as_secs_f64(),
                    stderr: self.stderr_tail(),
                })
            }
        }
    }

    fn kill(&mut self) {
        self.closed = true;
        self.stdin = None;
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Runs the scripted expert from the current state (after a reset) until success or
    /// `max_steps`, returning the recorded frames (timestamps at the environment's fps).
    pub fn expert_rollout(&mut self, max_steps: usize) -> Result<ExpertRollout> {
        let m = self.request(
            "expert",
            json!({"max_steps": max_steps, "stop_on_success": true}),
        )?;
        let h = &m.header;
        let op = "expert";
        let steps = h["steps"]
            .as_u64()
            .ok_or_else(|| proto(op, "missing steps"))? as usize;
        let states = f32_matrix(&m, &h["states"], steps, self.spec.state_dim, op)?;
        let actions = f32_matrix(&m, &h["actions"], steps, self.spec.action_dim, op)?;
        let mut cams: Vec<(String, Vec<Image>)> = Vec::new();
        if let Some(imgs) = h["images"].as_object() {
            for (cam, v) in imgs {
                cams.push((cam.clone(), image_stack(&m, v, steps, op)?));
            }
        }
        let fps = f64::from(self.spec.fps.max(1.0));
        let mut frames = Vec::with_capacity(steps);
        let mut cams_iter: Vec<(String, std::vec::IntoIter<Image>)> =
            cams.into_iter().map(|(c, v)| (c, v.into_iter())).collect();
        for (i, (state, action)) in states.into_iter().zip(actions).enumerate() {
            frames.push(Frame {
                frame_index: i,
                timestamp: (i as f64 / fps) as f32,
                state,
                action,
                images: cams_iter
                    .iter_mut()
                    .filter_map(|(c, it)| it.next().map(|img| (c.clone(), img)))
                    .collect(),
            });
        }
        let rewards = h["rewards"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|r| r.as_f64().map(|r| r as f32))
                    .collect()
            })
            .unwrap_or_default();
        Ok(ExpertRollout {
            frames,
            success: h["success"].as_bool().unwrap_or(false),
            rewards,
            final_observation: observation(&m, &h["final_observation"], op)?,
        })
    }

    /// Asks the server to exit and waits for it; returns its exit status.
    pub fn shutdown(mut self) -> Result<ExitStatus> {
        self.shutdown_inner()
    }

    fn shutdown_inner(&mut self) -> Result<ExitStatus> {
        if self.closed {
            return self
                .exit_status(Duration::from_secs(5))
                .ok_or(Error::Closed);
        }
        let r = self.request_with("shutdown", json!({}), Duration::from_secs(10));
        self.closed = true;
        self.stdin = None;
        r?;
        match self.exit_status(Duration::from_secs(10)) {
            Some(s) => Ok(s),
            None => {
                self.kill();
                Err(Error::Timeout {
                    op: "shutdown".into(),
                    seconds: 10.0,
                    stderr: self.stderr_tail(),
                })
            }
        }
    }

    fn task(&self, name: &str) -> Task {
        self.spec
            .tasks
            .iter()
            .find(|t| t.name.as_deref() == Some(name))
            .cloned()
            .unwrap_or_else(|| Task {
                index: 0,
                instruction: name.to_string(),
                name: Some(name.to_string()),
            })
    }
}

impl Drop for SimClient {
    fn drop(&mut self) {
        if !self.closed {
            let _ = self.request_with("shutdown", json!({}), Duration::from_secs(5));
            self.stdin = None;
            if self.exit_status(Duration::from_secs(5)).is_none() {
                let _ = self.child.kill();
            }
        }
        let _ = self.child.wait();
    }
}

impl Environment for SimClient {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, request: &ResetRequest) -> stellar_data::Result<EpisodeStart> {
        let mut args = json!({"task": request.task});
        if let Some(s) = request.seed {
            args["seed"] = json!(s);
        }
        if let Some(c) = &request.config {
            args["config"] = c.clone();
        }
        let m = self.request("reset", args)?;
        let obs = observation(&m, &m.header["observation"], "reset")?;
        Ok(EpisodeStart {
            observation: obs,
            task: self.task(&request.task),
            config: m.header["config"].clone(),
        })
    }

    fn step(&mut self, action: &[f32]) -> stellar_data::Result<StepOutcome> {
        self.step_chunk(&[action.to_vec()])
    }

    fn step_chunk(&mut self, actions: &[Vec<f32>]) -> stellar_data::Result<StepOutcome> {
        if let Some((i, a)) = actions
            .iter()
            .enumerate()
            .find(|(_, a)| a.len() != self.spec.action_dim)
        {
            return Err(stellar_data::Error::Shape {
                what: format!("action {i} of the chunk"),
                expected: self.spec.action_dim,
                actual: a.len(),
            });
        }
        let m = self.request("step", json!({"actions": actions}))?;
        let h = &m.header;
        Ok(StepOutcome {
            observation: observation(&m, &h["observation"], "step")?,
            reward: h["reward"].as_f64().unwrap_or(0.0) as f32,
            success: h["success"].as_bool().unwrap_or(false),
            done: h["done"].as_bool().unwrap_or(false),
            executed: h["executed"].as_u64().unwrap_or(0) as usize,
            episode_step: h["episode_step"].as_u64().unwrap_or(0) as usize,
        })
    }

    fn close(&mut self) -> stellar_data::Result<()> {
        self.shutdown_inner().map(|_| ()).map_err(Into::into)
    }
}

fn proto(op: &str, message: impl Into<String>) -> Error {
    Error::Protocol {
        op: op.into(),
        message: message.into(),
    }
}

fn parse_hello(h: &Value, cfg: &SimConfig) -> Result<EnvSpec> {
    let op = "hello";
    let dim = |k: &str| {
        h[k].as_u64()
            .map(|v| v as usize)
            .ok_or_else(|| proto(op, format!("missing {k}")))
    };
    let tasks = h["tasks"]
        .as_array()
        .ok_or_else(|| proto(op, "missing tasks"))?
        .iter()
        .map(|t| {
            Ok(Task {
                index: t["index"]
                    .as_u64()
                    .ok_or_else(|| proto(op, "task without index"))?
                    as usize,
                instruction: t["instruction"].as_str().unwrap_or_default().to_string(),
                name: t["name"].as_str().map(String::from),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(EnvSpec {
        backend: h["backend"].as_str().unwrap_or(&cfg.backend).to_string(),
        backend_version: h["backend_version"]
            .as_str()
            .unwrap_or_default()
            .to_string(),
        tasks,
        state_dim: dim("state_dim")?,
        action_dim: dim("action_dim")?,
        cameras: cfg.cameras.clone(),
        image_size: cfg.image_size,
        max_steps: dim("max_steps")?,
        fps: h["fps"].as_f64().unwrap_or(0.0) as f32,
    })
}

fn blob<'a>(m: &'a Message, v: &Value, op: &str) -> Result<&'a [u8]> {
    let i = v["blob"]
        .as_u64()
        .ok_or_else(|| proto(op, "missing blob index"))? as usize;
    m.blobs
        .get(i)
        .map(Vec::as_slice)
        .ok_or_else(|| proto(op, format!("blob {i} missing ({} sent)", m.blobs.len())))
}

fn shape(v: &Value, op: &str) -> Result<Vec<usize>> {
    v["shape"]
        .as_array()
        .and_then(|a| a.iter().map(|d| d.as_u64().map(|d| d as usize)).collect())
        .ok_or_else(|| proto(op, "missing shape"))
}

fn f32_matrix(m: &Message, v: &Value, rows: usize, cols: usize, op: &str) -> Result<Vec<Vec<f32>>> {
    let b = blob(m, v, op)?;
    if rows == 0 {
        return Ok(Vec::new());
    }
    if b.len() != rows * cols * 4 {
        return Err(proto(
            op,
            format!(
                "matrix blob has {} bytes, {rows}x{cols} f32 need {}",
                b.len(),
                rows * cols * 4
            ),
        ));
    }
    let flat: Vec<f32> = b
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Ok(flat.chunks_exact(cols).map(<[f32]>::to_vec).collect())
}

fn image_stack(m: &Message, v: &Value, n: usize, op: &str) -> Result<Vec<Image>> {
    let s = shape(v, op)?;
    let b = blob(m, v, op)?;
    if s.len() != 4 || s[0] != n {
        return Err(proto(op, format!("image stack shape {s:?} for {n} frames")));
    }
    let per = s[1] * s[2] * s[3];
    if b.len() != per * n {
        return Err(proto(
            op,
            format!(
                "image stack has {} bytes, shape {s:?} needs {}",
                b.len(),
                per * n
            ),
        ));
    }
    b.chunks_exact(per.max(1))
        .map(|c| Image::new(s[1], s[2], s[3], c.to_vec()).map_err(Error::from))
        .collect()
}

fn observation(m: &Message, v: &Value, op: &str) -> Result<Observation> {
    let state = v["state"]
        .as_array()
        .ok_or_else(|| proto(op, "observation without state"))?
        .iter()
        .map(|x| x.as_f64().map(|x| x as f32))
        .collect::<Option<Vec<f32>>>()
        .ok_or_else(|| proto(op, "non-numeric state"))?;
    let mut images = BTreeMap::new();
    if let Some(imgs) = v["images"].as_object() {
        for (cam, iv) in imgs {
            let s = shape(iv, op)?;
            if s.len() != 3 {
                return Err(proto(op, format!("image {cam} shape {s:?}")));
            }
            images.insert(
                cam.clone(),
                Image::new(s[0], s[1], s[2], blob(m, iv, op)?.to_vec())?,
            );
        }
    }
    Ok(Observation { state, images })
}
