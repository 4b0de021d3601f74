//! The HTTP API: routes, authentication, and what each request does.
//!
//! | route | does |
//! |---|---|
//! | `POST /v1/episodes` | body: one MCAP recording. `201` + id when accepted (durable), `200` + the same id for content already accepted, `4xx` naming the problem otherwise |
//! | `GET /v1/episodes/{id}` | where an accepted upload is: `spooled` or `appended` (with its episode index) |
//! | `POST /v1/tasks/close` | `{"tasks": [instructions], "end": bool}`: closes tasks / ends the stream, in the dataset's closing record |
//! | `GET /v1/status` | per robot, per task, the learner |
//!
//! Every route needs `Authorization: Bearer <token>` of a robot in the tokens file; without it
//! the answer is `401` and nothing is written.

use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

use axum::Json;
use axum::Router;
use axum::body::Body;
use axum::extract::{DefaultBodyLimit, Path as UrlPath, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde::{Deserialize, Serialize};
use stellar_mcap::{RecordingLayout, read_recording};
use tokio::sync::watch;

use crate::embodiment::Embodiment;
use crate::registry::{EpisodeState, Registry};
use crate::spool::{Spool, SpoolEntry, content_id};
use crate::status::LearnerHook;
use crate::stream::StreamRecord;
use crate::tokens::TokenStore;
use crate::writer::Command;

/// A refused request: the status and a message naming the problem (sent as
/// `{"error": message}`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rejection {
    /// HTTP status.
    pub status: StatusCode,
    /// What is wrong.
    pub message: String,
}

impl Rejection {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }
}

impl IntoResponse for Rejection {
    fn into_response(self) -> Response {
        let mut r = (
            self.status,
            Json(serde_json::json!({ "error": self.message })),
        )
            .into_response();
        if self.status == StatusCode::UNAUTHORIZED {
            r.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer"),
            );
        }
        r
    }
}

/// The answer to an upload.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct UploadReceipt {
    /// The episode's id: the SHA-256 of the upload.
    pub id: String,
    /// The task (instruction) it was assigned to.
    pub task: String,
    /// True when the same content had been accepted before (nothing new was stored).
    pub duplicate: bool,
}

/// Where an accepted upload is.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct EpisodeInfo {
    /// The id.
    pub id: String,
    /// `spooled` (durable, not yet in the dataset) or `appended`.
    pub state: String,
    /// The task.
    pub task: String,
    /// Episode index in the dataset, once appended.
    pub episode_index: Option<usize>,
}

/// The body of `POST /v1/tasks/close`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct CloseRequest {
    /// Instructions of the tasks that are complete.
    #[serde(default)]
    pub tasks: Vec<String>,
    /// No new task will follow.
    #[serde(default)]
    pub end: bool,
}

/// What the handlers share.
pub(crate) struct App {
    pub tokens: TokenStore,
    pub spool: Arc<Spool>,
    pub registry: Arc<Mutex<Registry>>,
    pub layout: RecordingLayout,
    pub fps: u32,
    pub queue: Mutex<Option<Sender<Command>>>,
    pub learner: LearnerHook,
    pub max_upload_bytes: usize,
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

impl App {
    fn registry(&self) -> std::sync::MutexGuard<'_, Registry> {
        self.registry.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn robot(&self, headers: &HeaderMap) -> Result<String, Rejection> {
        let auth = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok());
        self.tokens.authenticate(auth).ok_or_else(|| {
            Rejection::new(
                StatusCode::UNAUTHORIZED,
                if auth.is_none() {
                    "missing `Authorization: Bearer <token>`"
                } else {
                    "the bearer token is not one of the tokens file's robots"
                },
            )
        })
    }

    fn send(&self, cmd: Command) -> Result<(), Rejection> {
        let queue = self.queue.lock().unwrap_or_else(|e| e.into_inner());
        queue
            .as_ref()
            .and_then(|q| q.send(cmd).ok())
            .ok_or_else(|| {
                Rejection::new(StatusCode::SERVICE_UNAVAILABLE, "the service is stopping")
            })
    }

    fn writer_down(&self) -> Result<(), Rejection> {
        match &self.registry().writer_error {
            Some(e) => Err(Rejection::new(
                StatusCode::SERVICE_UNAVAILABLE,
                format!("the dataset writer has stopped ({e}); restart the service"),
            )),
            None => Ok(()),
        }
    }

    /// Validates and spools one new upload (blocking: file I/O and MCAP decoding).
    fn accept(&self, id: &str, robot: &str, bytes: &[u8]) -> Result<String, Rejection> {
        self.writer_down()?;
        let internal = |e: crate::Error| {
            Rejection::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("upload {id}: {e}"),
            )
        };
        let staged = self.spool.stage(id, bytes).map_err(internal)?;
        let result = self.accept_staged(id, robot, bytes.len() as u64, &staged);
        if result.is_err() {
            self.spool.discard(&staged);
        }
        result
    }

    fn accept_staged(
        &self,
        id: &str,
        robot: &str,
        size: u64,
        staged: &std::path::Path,
    ) -> Result<String, Rejection> {
        let unprocessable = |m: String| {
            let m = m.replace(&staged.display().to_string(), &format!("upload {id}"));
            Rejection::new(StatusCode::UNPROCESSABLE_ENTITY, m)
        };
        let rec = read_recording(staged, &self.layout).map_err(|e| unprocessable(e.to_string()))?;
        let task = rec.instruction.clone();
        rec.clone()
            .into_episode(
                0,
                stellar_data::Task {
                    index: 0,
                    instruction: task.clone(),
                    name: None,
                },
            )
            .validate()
            .map_err(|e| unprocessable(format!("upload {id}: {e}")))?;
        {
            let mut reg = self.registry();
            if let Some(emb) = &reg.embodiment {
                emb.check(&rec)
                    .map_err(|m| unprocessable(format!("upload {id}: {m}")))?;
            }
            if let Some(why) = reg.refuses(&task) {
                return Err(Rejection::new(StatusCode::CONFLICT, why));
            }
            if reg.embodiment.is_none() {
                // The first upload of a new dataset fixes its embodiment.
                reg.embodiment = Some(Embodiment::of_recording(&rec, self.fps));
            }
            reg.task_mut(&task).pending += 1;
        }
        let entry = SpoolEntry {
            id: id.to_string(),
            robot: robot.to_string(),
            bytes: size,
            received_ms: now_ms(),
            task: task.clone(),
        };
        if let Err(e) = self.spool.commit(staged, &entry) {
            let mut reg = self.registry();
            let c = reg.task_mut(&task);
            c.pending = c.pending.saturating_sub(1);
            return Err(Rejection::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("upload {id}: {e}"),
            ));
        }
        {
            let mut reg = self.registry();
            reg.episodes
                .insert(id.to_string(), EpisodeState::Spooled { task: task.clone() });
            let r = reg.robot_mut(robot);
            r.episodes += 1;
            r.bytes += size;
            r.last_upload_ms = Some(entry.received_ms);
        }
        // Durable from here on: a failed hand-over is appended at the next start.
        if let Err(e) = self.send(Command::Append(entry)) {
            tracing::warn!("upload {id} spooled, not queued: {}", e.message);
        }
        Ok(task)
    }
}

type Shared = State<Arc<App>>;

fn receipt(status: StatusCode, id: String, task: String, duplicate: bool) -> Response {
    (
        status,
        Json(UploadReceipt {
            id,
            task,
            duplicate,
        }),
    )
        .into_response()
}

async fn upload(State(app): Shared, headers: HeaderMap, body: Body) -> Response {
    let robot = match app.robot(&headers) {
        Ok(r) => r,
        Err(e) => return e.into_response(),
    };
    let bytes = match axum::body::to_bytes(body, app.max_upload_bytes).await {
        Ok(b) => b,
        Err(e) => {
            app.registry().robot_mut(&robot).rejected += 1;
            return Rejection::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!(
                    "the upload could not be read whole (at most {} bytes): {e}",
                    app.max_upload_bytes
                ),
            )
            .into_response();
        }
    };
    if bytes.is_empty() {
        app.registry().robot_mut(&robot).rejected += 1;
        return Rejection::new(
            StatusCode::BAD_REQUEST,
            "empty upload: the body must be one MCAP recording",
        )
        .into_response();
    }
    let id = content_id(&bytes);
    let publish = loop {
        let wait = {
            let mut reg = app.registry();
            match reg.episodes.get(&id).cloned() {
                Some(EpisodeState::Spooled { task } | EpisodeState::Appended { task, .. }) => {
                    reg.robot_mut(&robot).duplicates += 1;
                    return receipt(StatusCode::OK, id, task, true);
                }
                Some(EpisodeState::InFlight(rx)) => rx,
                None => {
                    let (tx, rx) = watch::channel(None);
                    reg.episodes.insert(id.clone(), EpisodeState::InFlight(rx));
                    break tx;
                }
            }
        };
        // The same content is being accepted by another request: take its outcome.
        let mut rx = wait;
        let outcome = rx.wait_for(Option::is_some).await.map(|o| o.clone());
        match outcome {
            Ok(Some(Err(rejection))) => return rejection.into_response(),
            Ok(_) => {}
            Err(_) => {
                // Its handler went away without an outcome (it cannot, short of a panic):
                // forget the stale entry and take the upload over.
                let mut reg = app.registry();
                if matches!(reg.episodes.get(&id), Some(EpisodeState::InFlight(r)) if r.has_changed().is_err())
                {
                    reg.episodes.remove(&id);
                }
            }
        }
    };
    // The blocking task runs to its end even when this request is dropped (the client went
    // away), so it, not this future, settles the upload's entry and tells the waiters.
    let worker = Arc::clone(&app);
    let (id2, robot2) = (id.clone(), robot.clone());
    let result = tokio::task::spawn_blocking(move || {
        let result = worker.accept(&id2, &robot2, &bytes);
        if result.is_err() {
            let mut reg = worker.registry();
            reg.episodes.remove(&id2);
            reg.robot_mut(&robot2).rejected += 1;
        }
        let _ = publish.send(Some(result.clone().map(|_| ())));
        result
    })
    .await
    .unwrap_or_else(|e| {
        Err(Rejection::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("upload {id}: {e}"),
        ))
    });
    match result {
        Ok(task) => receipt(StatusCode::CREATED, id, task, false),
        Err(e) => {
            tracing::info!(robot, "upload refused: {}", e.message);
            e.into_response()
        }
    }
}

async fn episode(State(app): Shared, headers: HeaderMap, UrlPath(id): UrlPath<String>) -> Response {
    if let Err(e) = app.robot(&headers) {
        return e.into_response();
    }
    let state = app.registry().episodes.get(&id).cloned();
    let info = match state {
        Some(EpisodeState::Spooled { task }) => EpisodeInfo {
            id,
            state: "spooled".into(),
            task,
            episode_index: None,
        },
        Some(EpisodeState::Appended { task, index }) => EpisodeInfo {
            id,
            state: "appended".into(),
            task,
            episode_index: Some(index),
        },
        Some(EpisodeState::InFlight(_)) | None => {
            return Rejection::new(StatusCode::NOT_FOUND, format!("no accepted upload {id}"))
                .into_response();
        }
    };
    Json(info).into_response()
}

async fn close(State(app): Shared, headers: HeaderMap, body: axum::body::Bytes) -> Response {
    if let Err(e) = app.robot(&headers) {
        return e.into_response();
    }
    let req: CloseRequest = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(e) => {
            return Rejection::new(
                StatusCode::BAD_REQUEST,
                format!(
                    "close request: expected {{\"tasks\": [instructions], \"end\": bool}}: {e}"
                ),
            )
            .into_response();
        }
    };
    if let Err(e) = app.writer_down() {
        return e.into_response();
    }
    {
        let mut reg = app.registry();
        for t in &req.tasks {
            match reg.tasks.get(t) {
                Some(c) if c.appended + c.pending > 0 => {}
                _ => {
                    let known: Vec<&String> = reg.tasks.keys().collect();
                    return Rejection::new(
                        StatusCode::NOT_FOUND,
                        format!("close request: task `{t}` has no episodes (tasks: {known:?})"),
                    )
                    .into_response();
                }
            }
        }
        for t in &req.tasks {
            reg.task_mut(t).closed = true;
        }
        reg.ended |= req.end;
    }
    let (tx, rx) = tokio::sync::oneshot::channel();
    if let Err(e) = app.send(Command::Close {
        tasks: req.tasks,
        end: req.end,
        reply: tx,
    }) {
        return e.into_response();
    }
    match rx.await {
        Ok(Ok(record)) => Json::<StreamRecord>(record).into_response(),
        Ok(Err(e)) => Rejection::new(StatusCode::SERVICE_UNAVAILABLE, e).into_response(),
        Err(_) => Rejection::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "the dataset writer has stopped",
        )
        .into_response(),
    }
}

async fn status(State(app): Shared, headers: HeaderMap) -> Response {
    if let Err(e) = app.robot(&headers) {
        return e.into_response();
    }
    let mut report = app.registry().report();
    report.learner = app.learner.get();
    Json(report).into_response()
}

/// The service's routes.
pub(crate) fn router(app: Arc<App>) -> Router {
    let limit = app.max_upload_bytes;
    Router::new()
        .route("/v1/episodes", post(upload))
        .route("/v1/episodes/{id}", get(episode))
        .route("/v1/tasks/close", post(close))
        .route("/v1/status", get(status))
        .layer(DefaultBodyLimit::max(limit))
        .with_state(app)
}
