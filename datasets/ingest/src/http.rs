//! The HTTP side's bounds: timeouts, how many uploads at once and how many bytes they may
//! buffer together, reading a body within them, and serving connections with a timer and a
//! graceful shutdown that has a deadline.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use axum::body::Body;
use axum::http::StatusCode;
use hyper::body::Body as _;
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::sync::watch;

use crate::log;

/// Bounds on connections and request bodies. [`Default`] gives the defaults documented on each
/// field.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HttpLimits {
    /// Uploads received at once; one more is a 503 with `Retry-After`. Default 32: twice the
    /// largest fleet the load benchmark runs, each upload validated on a thread of its own.
    pub max_concurrent_uploads: usize,
    /// Bytes of upload bodies held in memory at once, over all uploads; an upload that would
    /// pass it is a 503 with `Retry-After`. Default 1 GiB: four uploads of the default 256 MiB
    /// limit, well under the memory of the machines the service runs on.
    pub max_buffered_bytes: usize,
    /// Time a client has to send a request's headers (also the TLS handshake's, and how long
    /// an idle keep-alive connection is kept); past it the connection is closed. Default 30 s:
    /// a robot sends its headers in milliseconds; 200 clients that never finish theirs are gone
    /// within the minute.
    pub header_timeout: Duration,
    /// Time a client has to send a whole request body; past it the answer is a 408. Default 10
    /// minutes: 256 MiB at 0.5 MB/s, a slow cellular uplink.
    pub body_timeout: Duration,
    /// Longest silence in the middle of a body; past it the answer is a 408. Default 30 s.
    pub body_idle_timeout: Duration,
    /// How long a shutdown waits for requests in progress before closing their connections.
    /// Default 10 s: an upload being validated finishes in well under a second; a client
    /// still sending a body is not worth waiting for (it retries, and uploads are idempotent).
    pub shutdown_grace: Duration,
    /// Uploads one robot may have in progress at once (bodies being received or validated);
    /// one more is a 429 with `Retry-After`. Default 8: a robot sends one episode at a time,
    /// 8 leaves room for a backlog sent in parallel and for retries of connections it believes
    /// dead, and one robot whose bodies trickle in holds at most a quarter of
    /// `max_concurrent_uploads`, so the rest of the fleet keeps uploading.
    pub max_uploads_per_robot: usize,
    /// Sustained upload requests per robot per minute (a token bucket refilled at this rate,
    /// counting every upload request, duplicates and refused ones included); past it a 429
    /// with `Retry-After` saying when the next is taken. Default 120 (2 a second): a robot
    /// records an episode in seconds, so only a retry loop or a faulty client sends more, and
    /// 2 a second of the largest uploads is well within what one robot's link carries.
    pub robot_uploads_per_minute: u32,
    /// Upload requests a robot may send at once above the sustained rate (the bucket's size).
    /// Default 60: a robot back from an outage sends a minute's worth of its queue without
    /// waiting, then goes at the sustained rate.
    pub robot_upload_burst: u32,
}

impl Default for HttpLimits {
    fn default() -> Self {
        Self {
            max_concurrent_uploads: 32,
            max_buffered_bytes: 1 << 30,
            header_timeout: Duration::from_secs(30),
            body_timeout: Duration::from_secs(600),
            body_idle_timeout: Duration::from_secs(30),
            shutdown_grace: Duration::from_secs(10),
            max_uploads_per_robot: 8,
            robot_uploads_per_minute: 120,
            robot_upload_burst: 60,
        }
    }
}

impl HttpLimits {
    /// Checks the limits make sense; the error names the field.
    pub(crate) fn check(&self) -> Result<(), (&'static str, String)> {
        for (field, v) in [
            ("max_concurrent_uploads", self.max_concurrent_uploads),
            ("max_uploads_per_robot", self.max_uploads_per_robot),
            (
                "robot_uploads_per_minute",
                self.robot_uploads_per_minute as usize,
            ),
            ("robot_upload_burst", self.robot_upload_burst as usize),
        ] {
            if v == 0 {
                return Err((field, "must be at least 1".into()));
            }
        }
        Ok(())
    }
}

/// Why a robot's upload is refused before its body is read (a 429).
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum Throttled {
    /// It has `max_uploads_per_robot` uploads in progress.
    InProgress(usize),
    /// It has used its burst; the next upload is taken in this many seconds.
    Rate(u64),
}

/// One robot's bucket and uploads in progress.
#[derive(Debug)]
struct RobotGate {
    tokens: f64,
    at: std::time::Instant,
    in_progress: usize,
}

/// The per-robot bounds on uploads: a token bucket of requests and a cap on uploads in
/// progress, keyed by the authenticated robot (so at most one entry per robot of the tokens
/// file).
#[derive(Debug)]
pub(crate) struct RobotGates {
    per_second: f64,
    burst: f64,
    max_in_progress: usize,
    robots: std::sync::Mutex<std::collections::HashMap<String, RobotGate>>,
}

/// An upload in progress, counted against its robot until dropped.
#[derive(Debug)]
pub(crate) struct RobotPass {
    gates: Arc<RobotGates>,
    robot: String,
}

impl RobotGates {
    pub fn new(limits: &HttpLimits) -> Arc<Self> {
        Arc::new(Self {
            per_second: f64::from(limits.robot_uploads_per_minute) / 60.0,
            burst: f64::from(limits.robot_upload_burst),
            max_in_progress: limits.max_uploads_per_robot,
            robots: std::sync::Mutex::new(Default::default()),
        })
    }

    /// Admits one upload of `robot`, or says why not. A refused request takes no token: a
    /// robot waiting as told gets in.
    pub fn admit(self: &Arc<Self>, robot: &str) -> Result<RobotPass, Throttled> {
        let now = std::time::Instant::now();
        let mut robots = self.robots.lock().unwrap_or_else(|e| e.into_inner());
        let gate = robots.entry(robot.to_string()).or_insert(RobotGate {
            tokens: self.burst,
            at: now,
            in_progress: 0,
        });
        let refill = now.duration_since(gate.at).as_secs_f64() * self.per_second;
        gate.tokens = (gate.tokens + refill).min(self.burst);
        gate.at = now;
        if gate.in_progress >= self.max_in_progress {
            return Err(Throttled::InProgress(gate.in_progress));
        }
        if gate.tokens < 1.0 {
            let wait = (1.0 - gate.tokens) / self.per_second;
            return Err(Throttled::Rate((wait.ceil() as u64).max(1)));
        }
        gate.tokens -= 1.0;
        gate.in_progress += 1;
        Ok(RobotPass {
            gates: Arc::clone(self),
            robot: robot.to_string(),
        })
    }
}

impl Drop for RobotPass {
    fn drop(&mut self) {
        let mut robots = self.gates.robots.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(g) = robots.get_mut(&self.robot) {
            g.in_progress = g.in_progress.saturating_sub(1);
        }
    }
}

/// Seconds a refused client is told to wait (`Retry-After`) when the service is busy.
pub(crate) const RETRY_AFTER_SECS: u64 = 2;

/// The bytes all uploads may hold in memory together.
#[derive(Debug)]
pub(crate) struct Budget {
    used: AtomicUsize,
    max: usize,
}

/// Bytes reserved from a [`Budget`], given back when dropped.
#[derive(Debug)]
pub(crate) struct Reservation {
    budget: Arc<Budget>,
    bytes: usize,
}

impl Budget {
    pub fn new(max: usize) -> Arc<Self> {
        Arc::new(Self {
            used: AtomicUsize::new(0),
            max,
        })
    }

    /// The budget's size.
    pub fn max(&self) -> usize {
        self.max
    }

    fn take(&self, n: usize) -> bool {
        self.used
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |used| {
                used.checked_add(n).filter(|&total| total <= self.max)
            })
            .is_ok()
    }

    /// Reserves `n` bytes, if that many are free.
    pub fn reserve(self: &Arc<Self>, n: usize) -> Option<Reservation> {
        self.take(n).then(|| Reservation {
            budget: Arc::clone(self),
            bytes: n,
        })
    }
}

impl Reservation {
    /// Grows the reservation to `total` bytes; false when the budget has not that many free.
    pub fn grow_to(&mut self, total: usize) -> bool {
        let extra = total.saturating_sub(self.bytes);
        if extra == 0 {
            return true;
        }
        if self.budget.take(extra) {
            self.bytes = total;
            true
        } else {
            false
        }
    }
}

impl Drop for Reservation {
    fn drop(&mut self) {
        self.budget.used.fetch_sub(self.bytes, Ordering::AcqRel);
    }
}

/// Reads a request body of at most `limit` bytes within `limits`' timeouts, growing
/// `reservation` (when given) as the bytes arrive. Errors are the status and the reason.
pub(crate) async fn read_body(
    mut body: Body,
    limit: usize,
    mut reservation: Option<&mut Reservation>,
    limits: &HttpLimits,
) -> Result<Vec<u8>, (StatusCode, String)> {
    let deadline = tokio::time::Instant::now() + limits.body_timeout;
    // The declared length was checked against `limit` before the body was touched.
    let mut out = Vec::with_capacity(reservation.as_ref().map_or(0, |r| r.bytes).min(limit));
    loop {
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        let wait = limits.body_idle_timeout.min(left);
        let next = std::future::poll_fn(|cx| Pin::new(&mut body).poll_frame(cx));
        let frame = match tokio::time::timeout(wait, next).await {
            Err(_) if wait == left => {
                return Err((
                    StatusCode::REQUEST_TIMEOUT,
                    format!(
                        "the body did not arrive within {:?} (body_timeout)",
                        limits.body_timeout
                    ),
                ));
            }
            Err(_) => {
                return Err((
                    StatusCode::REQUEST_TIMEOUT,
                    format!(
                        "no body data for {:?} after {} bytes (body_idle_timeout)",
                        limits.body_idle_timeout,
                        out.len()
                    ),
                ));
            }
            Ok(None) => return Ok(out),
            Ok(Some(Err(e))) => {
                return Err((
                    StatusCode::BAD_REQUEST,
                    format!("the body could not be read after {} bytes: {e}", out.len()),
                ));
            }
            Ok(Some(Ok(frame))) => frame,
        };
        let Ok(data) = frame.into_data() else {
            continue; // trailers
        };
        let total = out.len().saturating_add(data.len());
        if total > limit {
            return Err((
                StatusCode::PAYLOAD_TOO_LARGE,
                format!("the body is more than the {limit} bytes this endpoint takes"),
            ));
        }
        if let Some(r) = reservation.as_deref_mut()
            && !r.grow_to(total)
        {
            return Err((
                StatusCode::SERVICE_UNAVAILABLE,
                format!(
                    "the uploads in progress hold the {} bytes the service buffers at most (max_buffered_bytes); retry later",
                    r.budget.max
                ),
            ));
        }
        out.extend_from_slice(&data);
    }
}

/// Serves `app` on the connections `accept` yields (plain TCP or TLS) until `shutdown`, with
/// hyper's timer set so that the header timeout applies; then stops accepting, asks every
/// connection to finish its request in progress, and closes what is left after
/// `limits.shutdown_grace`.
pub(crate) async fn serve_connections<A, F, IO>(
    listener: tokio::net::TcpListener,
    accept: A,
    app: axum::Router,
    limits: HttpLimits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) where
    A: Fn(tokio::net::TcpStream) -> F + Clone + Send + 'static,
    F: Future<Output = Option<IO>> + Send + 'static,
    IO: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut connections = tokio::task::JoinSet::new();
    tokio::pin!(shutdown);
    loop {
        let (tcp, peer) = tokio::select! {
            () = &mut shutdown => break,
            // Reap finished connections so the set does not grow with every one served.
            Some(_) = connections.join_next(), if !connections.is_empty() => continue,
            accepted = listener.accept() => match accepted {
                Ok(a) => a,
                Err(e) => {
                    log::warn(format_args!("accepting a connection: {e}"));
                    // Out of file descriptors, say: do not spin.
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        let _ = tcp.set_nodelay(true);
        let (accept, app, mut stop, header_timeout) = (
            accept.clone(),
            app.clone(),
            stop_rx.clone(),
            limits.header_timeout,
        );
        connections.spawn(async move {
            let io = match tokio::time::timeout(header_timeout, accept(tcp)).await {
                Ok(Some(io)) => io,
                Ok(None) => return,
                Err(_) => {
                    tracing::debug!(%peer, "TLS handshake timed out");
                    return;
                }
            };
            let service = hyper_util::service::TowerToHyperService::new(app);
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder
                .timer(hyper_util::rt::TokioTimer::new())
                .header_read_timeout(header_timeout);
            let conn = builder.serve_connection(hyper_util::rt::TokioIo::new(io), service);
            // The watch's guard is not `Send`: drop it inside this future, not across the await.
            let stopping = async move {
                let _ = stop.wait_for(|stopping| *stopping).await;
            };
            tokio::pin!(conn, stopping);
            tokio::select! {
                result = conn.as_mut() => {
                    if let Err(e) = result {
                        tracing::debug!(%peer, "connection: {e}");
                    }
                }
                () = &mut stopping => {
                    // Finish the request in progress, then close; idle connections close now.
                    conn.as_mut().graceful_shutdown();
                    let _ = conn.await;
                }
            }
        });
    }
    drop(listener);
    let _ = stop_tx.send(true);
    let open = connections.len();
    if open > 0 {
        log::info(format_args!(
            "stopping: waiting up to {:?} for {open} connection(s) to finish",
            limits.shutdown_grace
        ));
    }
    let deadline = tokio::time::sleep(limits.shutdown_grace);
    tokio::pin!(deadline);
    loop {
        tokio::select! {
            () = &mut deadline => {
                log::warn(format_args!(
                    "stopping: closing {} connection(s) still open after {:?} (shutdown_grace)",
                    connections.len(),
                    limits.shutdown_grace
                ));
                connections.abort_all();
                while connections.join_next().await.is_some() {}
                break;
            }
            next = connections.join_next() => if next.is_none() { break },
        }
    }
}
