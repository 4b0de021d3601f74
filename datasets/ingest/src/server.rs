//! The HTTP API: routes, authentication, and what each request does.
//!
//! | route | does |
//! |---|---|
//! | `POST /v1/episodes` | body: one MCAP recording. `201` + id when accepted (durable), `200` + the same id for content already accepted, `4xx` naming the problem otherwise |
//! | `GET /v1/episodes/{id}` | where an accepted upload is: `spooled` or `appended` (with its episode index) |
//! | `POST /v1/tasks/close` | `{"tasks": [instructions], "end": bool}`: closes tasks / ends the stream, in the dataset's closing record |
//! | `GET /v1/status` | per robot, per task, the learner |
//!
//! Every request is authenticated before its body is read: without `Authorization: Bearer
//! <token>` of a robot or an operator in the tokens file the answer is `401` whatever the body,
//! and nothing is read or written. Then the role: robots upload and read (their own status,
//! their uploads); only operators close tasks and end the stream (`403` for a robot), and
//! operators do not upload. Then the size: a `Content-Length` over the endpoint's limit is a
//! `413` before any of the body is read. Uploads at once and the bytes they buffer together are
//! bounded ([`HttpLimits`](crate::HttpLimits)): past either the answer is a `503` with
//! `Retry-After`. So are each robot's: its uploads in progress and its rate of upload requests
//! (a token bucket); past either the answer is a `429` with `Retry-After` (for the rate: the
//! seconds until its next request is taken), before its body is read. A body that does not
//! arrive in time is a `408`. Every refusal is logged with who sent it, the reason and the
//! size.

use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

use axum::Json;
use axum::Router;
use axum::body::Body;
use axum::extract::{Extension, Path as UrlPath, Request, State};
use axum::http::{HeaderMap, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde::{Deserialize, Serialize};
use stellar_mcap::{RecordingLayout, RecordingLimits, read_recording_bytes_with};
use tokio::sync::{Semaphore, watch};

use crate::embodiment::Embodiment;
use crate::http::{Budget, HttpLimits, RETRY_AFTER_SECS, RobotGates, Throttled, read_body};
use crate::log;
use crate::registry::{EpisodeState, Registry};
use crate::spool::{Spool, SpoolEntry, content_id};
use crate::status::LearnerHook;
use crate::stream::StreamRecord;
use crate::tokens::{Principal, Role, TokenStore};
use crate::writer::{Command, episode_of};

/// Largest body of the endpoints other than uploads (a close request is a few hundred bytes).
const CONTROL_BODY_LIMIT: usize = 64 << 10;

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
        if self.status == StatusCode::SERVICE_UNAVAILABLE {
            r.headers_mut().insert(
                header::RETRY_AFTER,
                header::HeaderValue::from(RETRY_AFTER_SECS),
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
    pub limits: RecordingLimits,
    pub http: HttpLimits,
    /// One permit per upload being received or validated.
    pub upload_slots: Arc<Semaphore>,
    /// The bytes upload bodies hold in memory, all together.
    pub buffered: Arc<Budget>,
    /// Each robot's request rate and uploads in progress.
    pub robots: Arc<RobotGates>,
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

    /// A refusal: logged with who sent the request (`-` when no one authenticated), the reason
    /// and the size, then answered.
    fn refuse(
        &self,
        who: Option<&Principal>,
        status: StatusCode,
        message: impl Into<String>,
        size: Option<u64>,
    ) -> Response {
        let rejection = Rejection::new(status, message);
        log_refusal(who, &rejection, size);
        rejection.into_response()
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

    /// Validates and spools one new upload (blocking: MCAP decoding and file I/O). The
    /// recording is read from memory under the configured limits; only a valid one touches the
    /// disk.
    fn accept(&self, id: &str, robot: &str, bytes: &[u8]) -> Result<String, Rejection> {
        self.writer_down()?;
        let unprocessable = |m: String| Rejection::new(StatusCode::UNPROCESSABLE_ENTITY, m);
        let name = format!("upload {id}");
        let rec = read_recording_bytes_with(
            std::path::Path::new(&name),
            bytes,
            &self.layout,
            &self.limits,
        )
        .map_err(|e| unprocessable(e.to_string()))?;
        let task = rec.instruction.clone();
        let claims = crate::writer::owned_claims(&rec);
        if !claims.is_empty() {
            // Not a refusal: the service writes these keys itself, the upload's are dropped.
            log::warn(format_args!(
                "upload {id} from robot {robot}: metadata claims {claims:?}, keys the service owns; dropped"
            ));
        }
        episode_of(rec.clone(), 0, 0, robot, id)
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
        let internal = |e: crate::Error| {
            Rejection::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("upload {id}: {e}"),
            )
        };
        let undo_pending = || {
            let mut reg = self.registry();
            let c = reg.task_mut(&task);
            c.pending = c.pending.saturating_sub(1);
        };
        let entry = SpoolEntry {
            id: id.to_string(),
            robot: robot.to_string(),
            bytes: bytes.len() as u64,
            received_ms: now_ms(),
            task: task.clone(),
        };
        let staged = match self.spool.stage(id, bytes) {
            Ok(s) => s,
            Err(e) => {
                undo_pending();
                return Err(internal(e));
            }
        };
        if let Err(e) = self.spool.commit(&staged, &entry) {
            self.spool.discard(&staged);
            undo_pending();
            return Err(internal(e));
        }
        {
            let mut reg = self.registry();
            reg.episodes
                .insert(id.to_string(), EpisodeState::Spooled { task: task.clone() });
            let r = reg.robot_mut(robot);
            r.episodes += 1;
            r.bytes += entry.bytes;
            r.last_upload_ms = Some(entry.received_ms);
        }
        // Durable from here on: a failed hand-over is appended at the next start.
        if let Err(e) = self.send(Command::Append(entry)) {
            log::warn(format_args!(
                "upload {id} spooled, not queued: {}",
                e.message
            ));
        }
        Ok(task)
    }
}

/// Logs a refusal: status, who (`robot r1`, `operator alice`, `-`), size, reason.
fn log_refusal(who: Option<&Principal>, rejection: &Rejection, size: Option<u64>) {
    let who = who.map_or_else(|| "-".to_string(), ToString::to_string);
    let size = size.map_or_else(|| "-".to_string(), |s| s.to_string());
    log::warn(format_args!(
        "refused {} from {who} (size {size}): {}",
        rejection.status.as_u16(),
        rejection.message
    ));
}

/// The request's `Content-Length`, when it has a valid one.
fn content_length(headers: &HeaderMap) -> Option<u64> {
    headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse().ok())
}

/// What a request asks to do, for the role check and the body limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Action {
    Upload,
    Close,
    Read,
}

impl Action {
    fn of(method: &Method, path: &str) -> Self {
        match (method, path.trim_end_matches('/')) {
            (&Method::POST, "/v1/episodes") => Action::Upload,
            (&Method::POST, "/v1/tasks/close") => Action::Close,
            _ => Action::Read,
        }
    }

    /// Why `role` may not do this, if it may not.
    fn refuses(self, role: Role) -> Option<&'static str> {
        match (self, role) {
            (Action::Close, Role::Robot) => Some(
                "only an operator token may close tasks or end the stream (robots upload and read their status)",
            ),
            (Action::Upload, Role::Operator) => Some(
                "operators do not upload episodes: an upload is stored as its robot's, so it needs that robot's token",
            ),
            _ => None,
        }
    }
}

/// Runs before every handler, before any of the body is read: authenticates (401), checks the
/// role (403) and the declared size (413), and hands the handler who it is.
async fn gate(State(app): Shared, mut req: Request, next: Next) -> Response {
    let size = content_length(req.headers());
    let auth = req.headers().get(header::AUTHORIZATION);
    let principal = match auth.map(|v| v.to_str()) {
        None => None,
        Some(Err(_)) => None,
        Some(Ok(value)) => app.tokens.authenticate(Some(value)),
    };
    let Some(principal) = principal else {
        let why = if auth.is_none() {
            "missing `Authorization: Bearer <token>`"
        } else {
            "the bearer token is not one of the tokens file's robots or operators"
        };
        return app.refuse(None, StatusCode::UNAUTHORIZED, why, size);
    };
    let action = Action::of(req.method(), req.uri().path());
    if let Some(why) = action.refuses(principal.role) {
        return app.refuse(Some(&principal), StatusCode::FORBIDDEN, why, size);
    }
    let limit = match action {
        Action::Upload => app.max_upload_bytes,
        Action::Close | Action::Read => CONTROL_BODY_LIMIT,
    };
    if let Some(n) = size
        && n > limit as u64
    {
        if action == Action::Upload {
            app.registry().robot_mut(&principal.id).rejected += 1;
        }
        return app.refuse(
            Some(&principal),
            StatusCode::PAYLOAD_TOO_LARGE,
            format!(
                "the body is {n} bytes (Content-Length), more than the {limit} this endpoint takes"
            ),
            size,
        );
    }
    req.extensions_mut().insert(principal);
    next.run(req).await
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

async fn upload(
    State(app): Shared,
    Extension(who): Extension<Principal>,
    headers: HeaderMap,
    body: Body,
) -> Response {
    let robot = who.id.clone();
    let declared = content_length(&headers);
    let refuse = |status: StatusCode, message: String, size: Option<u64>| {
        app.registry().robot_mut(&robot).rejected += 1;
        app.refuse(Some(&who), status, message, size)
    };
    // The robot's own bounds first (a robot flooding the service takes none of the shared
    // slots), then the service's; all are taken before the body is read, and held until the
    // upload is settled.
    let pass = match app.robots.admit(&robot) {
        Ok(pass) => pass,
        Err(throttled) => {
            let (message, wait) = match throttled {
                Throttled::InProgress(n) => (
                    format!(
                        "robot {robot} has {n} uploads in progress, the most one robot may (max_uploads_per_robot); retry later"
                    ),
                    RETRY_AFTER_SECS,
                ),
                Throttled::Rate(wait) => (
                    format!(
                        "robot {robot} sent more than {} uploads a minute, a burst of {} (robot_uploads_per_minute, robot_upload_burst); retry in {wait} s",
                        app.http.robot_uploads_per_minute, app.http.robot_upload_burst
                    ),
                    wait,
                ),
            };
            app.registry().robot_mut(&robot).throttled += 1;
            let mut r = app.refuse(Some(&who), StatusCode::TOO_MANY_REQUESTS, message, declared);
            r.headers_mut()
                .insert(header::RETRY_AFTER, header::HeaderValue::from(wait));
            return r;
        }
    };
    let Ok(slot) = Arc::clone(&app.upload_slots).try_acquire_owned() else {
        return refuse(
            StatusCode::SERVICE_UNAVAILABLE,
            format!(
                "{} uploads are in progress, the most the service takes at once (max_concurrent_uploads); retry later",
                app.http.max_concurrent_uploads
            ),
            declared,
        );
    };
    let declared_bytes = declared.map_or(0, |n| n as usize);
    let Some(mut reservation) = app.buffered.reserve(declared_bytes) else {
        return refuse(
            StatusCode::SERVICE_UNAVAILABLE,
            format!(
                "the uploads in progress hold the {} bytes the service buffers at most (max_buffered_bytes); retry later",
                app.buffered.max()
            ),
            declared,
        );
    };
    let bytes = match read_body(
        body,
        app.max_upload_bytes,
        Some(&mut reservation),
        &app.http,
    )
    .await
    {
        Ok(b) => b,
        Err((status, message)) => return refuse(status, format!("upload: {message}"), declared),
    };
    if bytes.is_empty() {
        return refuse(
            StatusCode::BAD_REQUEST,
            "empty upload: the body must be one MCAP recording".into(),
            Some(0),
        );
    }
    let size = Some(bytes.len() as u64);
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
            Ok(Some(Err(rejection))) => {
                log_refusal(Some(&who), &rejection, size);
                return rejection.into_response();
            }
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
        // Held until the upload is settled: the bytes stay counted while they are in memory.
        let _held = (pass, slot, reservation);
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
            log_refusal(Some(&who), &e, size);
            e.into_response()
        }
    }
}

async fn episode(
    State(app): Shared,
    Extension(who): Extension<Principal>,
    UrlPath(id): UrlPath<String>,
) -> Response {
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
            let shown: String = id.chars().take(64).collect();
            return app.refuse(
                Some(&who),
                StatusCode::NOT_FOUND,
                format!("no accepted upload {shown}"),
                None,
            );
        }
    };
    Json(info).into_response()
}

async fn close(
    State(app): Shared,
    Extension(who): Extension<Principal>,
    headers: HeaderMap,
    body: Body,
) -> Response {
    let declared = content_length(&headers);
    let body = match read_body(body, CONTROL_BODY_LIMIT, None, &app.http).await {
        Ok(b) => b,
        Err((status, message)) => {
            return app.refuse(
                Some(&who),
                status,
                format!("close request: {message}"),
                declared,
            );
        }
    };
    let req: CloseRequest = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(e) => {
            return app.refuse(
                Some(&who),
                StatusCode::BAD_REQUEST,
                format!(
                    "close request: expected {{\"tasks\": [instructions], \"end\": bool}}: {e}"
                ),
                declared,
            );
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
                    let message =
                        format!("close request: task `{t}` has no episodes (tasks: {known:?})");
                    drop(reg);
                    return app.refuse(Some(&who), StatusCode::NOT_FOUND, message, declared);
                }
            }
        }
        for t in &req.tasks {
            reg.task_mut(t).closed = true;
        }
        reg.ended |= req.end;
    }
    log::info(format_args!(
        "{who} closes tasks {:?}{}",
        req.tasks,
        if req.end { " and ends the stream" } else { "" }
    ));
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

async fn status(State(app): Shared, Extension(who): Extension<Principal>) -> Response {
    let mut report = app.registry().report();
    // A robot sees the tasks and its own counters, not the rest of the fleet.
    if who.role == Role::Robot {
        report.robots.retain(|id, _| *id == who.id);
    }
    report.learner = app.learner.get();
    Json(report).into_response()
}

/// Anything else, once authenticated.
async fn not_found(
    State(app): Shared,
    Extension(who): Extension<Principal>,
    req: Request,
) -> Response {
    let path: String = req.uri().path().chars().take(128).collect();
    app.refuse(
        Some(&who),
        StatusCode::NOT_FOUND,
        format!("no such endpoint: {} {path:?}", req.method()),
        None,
    )
}

/// The service's routes.
pub(crate) fn router(app: Arc<App>) -> Router {
    // The gate wraps every route and the fallback, so nothing is reached unauthenticated.
    Router::new()
        .route("/v1/episodes", post(upload))
        .route("/v1/episodes/{id}", get(episode))
        .route("/v1/tasks/close", post(close))
        .route("/v1/status", get(status))
        .fallback(not_found)
        .layer(middleware::from_fn_with_state(Arc::clone(&app), gate))
        .with_state(app)
}
