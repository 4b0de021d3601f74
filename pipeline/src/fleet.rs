//! A simulated robot of the fleet: records an episode as a robot does (ROS 2 JointState state
//! and command messages in MCAP, through the robot sink's log) and uploads it to
//! `stellar serve`, retrying until the service has it.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use stellar_data::Frame;
use stellar_robot::{CommandTransport, JointCommand, McapLog};

/// Topic of the measured joint state (`stellar serve --state-topic`'s default).
pub const STATE_TOPIC: &str = "/joint_states";
/// Topic of the joint commands (`stellar serve --action-topic`'s default).
pub const ACTION_TOPIC: &str = "/joint_command";
/// Wall-clock time the recordings start at (any; episodes are timed from their start).
const T0_NS: u64 = 1_700_000_000_000_000_000;

/// Records `frames` to `path`: at step k (time `k * period_ns`) the state on [`STATE_TOPIC`]
/// and the action on [`ACTION_TOPIC`], the instruction in the `task` metadata record. Returns
/// the file's bytes.
pub fn record_episode(
    path: &Path,
    instruction: &str,
    frames: &[Frame],
    names: (&[String], &[String]),
    period_ns: u64,
) -> anyhow::Result<Vec<u8>> {
    let mut log = McapLog::create(path)?;
    for (k, f) in frames.iter().enumerate() {
        let stamp_ns = T0_NS + k as u64 * period_ns;
        for (topic, n, v) in [
            (STATE_TOPIC, names.0, &f.state),
            (ACTION_TOPIC, names.1, &f.action),
        ] {
            log.send(&JointCommand {
                topic: topic.into(),
                stamp_ns,
                names: n.to_vec(),
                positions: v.iter().map(|&x| f64::from(x)).collect(),
            })?;
        }
    }
    log.write_metadata(
        "task",
        BTreeMap::from([
            ("instruction".to_string(), instruction.to_string()),
            ("success".to_string(), "true".to_string()),
        ]),
    )?;
    log.finish()?;
    std::fs::read(path).with_context(|| format!("reading back {}", path.display()))
}

/// What the service said to an upload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Uploaded {
    /// The episode's id.
    pub id: String,
    /// Whether the service had it already.
    pub duplicate: bool,
    /// Attempts it took.
    pub attempts: usize,
}

/// An HTTP(S) client of `stellar serve` for one robot.
pub struct Uploader {
    agent: ureq::Agent,
    base: String,
    token: String,
    /// Keep retrying a failed upload (no connection, 408, 429, 5xx) this long.
    pub retry_for: Duration,
    /// Give up after this many attempts, however little of `retry_for` they took.
    pub max_attempts: usize,
    /// Longest wait between two attempts, whatever the service's `Retry-After` says.
    pub max_wait: Duration,
}

/// The answer to one attempt, for [`Uploader::upload`]'s decision.
#[derive(Debug, PartialEq, Eq)]
enum Attempt {
    /// Stored (201) or already there (200).
    Done(Uploaded),
    /// Worth another try after at least this long (the service's `Retry-After`, if it gave
    /// one), for this reason.
    Retry(Option<Duration>, String),
    /// Refused for good: a 4xx other than 408 and 429.
    Refused(u16, String),
}

/// Seconds of a `Retry-After` header (the delay form; an HTTP date is not used by the
/// service and is ignored).
fn retry_after(value: Option<&str>) -> Option<Duration> {
    value?.trim().parse::<u64>().ok().map(Duration::from_secs)
}

/// Whether a status is worth retrying: the request timed out (408), the robot was throttled
/// (429) or the service is busy or failing (5xx).
fn retryable(code: u16) -> bool {
    code == 408 || code == 429 || code >= 500
}

impl Uploader {
    /// A client of `base` (`http://HOST:PORT` or `https://...`), trusting `cacert` (PEM) for
    /// HTTPS when given.
    pub fn new(base: &str, token: &str, cacert: Option<&Path>) -> anyhow::Result<Self> {
        let mut cfg = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(60)));
        if let Some(pem) = cacert {
            let text = std::fs::read(pem).with_context(|| format!("reading {}", pem.display()))?;
            let certs = ureq::tls::parse_pem(&text)
                .filter_map(|item| match item {
                    Ok(ureq::tls::PemItem::Certificate(c)) => Some(c),
                    _ => None,
                })
                .collect::<Vec<_>>();
            if certs.is_empty() {
                bail!("{}: no PEM certificate", pem.display());
            }
            cfg = cfg.tls_config(
                ureq::tls::TlsConfig::builder()
                    .root_certs(ureq::tls::RootCerts::Specific(Arc::new(certs)))
                    .build(),
            );
        }
        Ok(Self {
            agent: cfg.build().into(),
            base: base.trim_end_matches('/').to_string(),
            token: token.to_string(),
            retry_for: Duration::from_secs(120),
            max_attempts: 100,
            max_wait: Duration::from_secs(30),
        })
    }

    fn attempt(&self, bytes: &[u8], attempt: usize) -> anyhow::Result<Attempt> {
        let outcome = self
            .agent
            .post(format!("{}/v1/episodes", self.base))
            .header("Authorization", format!("Bearer {}", self.token))
            .send(bytes);
        let mut resp = match outcome {
            Ok(resp) => resp,
            Err(e) => return Ok(Attempt::Retry(None, e.to_string())),
        };
        let code = resp.status().as_u16();
        let after = retry_after(
            resp.headers()
                .get("retry-after")
                .and_then(|v| v.to_str().ok()),
        );
        let text = resp.body_mut().read_to_string().unwrap_or_default();
        Ok(match code {
            200 | 201 => {
                let v: serde_json::Value = serde_json::from_str(&text)
                    .with_context(|| format!("the service's receipt: {text}"))?;
                Attempt::Done(Uploaded {
                    id: v["id"].as_str().unwrap_or_default().to_string(),
                    duplicate: v["duplicate"].as_bool().unwrap_or(false),
                    attempts: attempt,
                })
            }
            c if retryable(c) => Attempt::Retry(after, format!("{c}: {text}")),
            c => Attempt::Refused(c, text),
        })
    }

    /// Uploads one recording. Retries while the service cannot be reached or answers 408,
    /// 429 or 5xx: after the service's `Retry-After` when it gives one (at most `max_wait`),
    /// else after a back-off doubling from 100 ms to 2 s, each wait with up to a quarter more
    /// at random (so throttled robots do not come back together). Gives up on any other 4xx
    /// at once (the message says why), or after `max_attempts` or `retry_for`.
    pub fn upload(&self, bytes: &[u8]) -> anyhow::Result<Uploaded> {
        let started = Instant::now();
        let mut backoff = Duration::from_millis(100);
        let mut attempt = 0;
        loop {
            attempt += 1;
            let (after, problem) = match self.attempt(bytes, attempt)? {
                Attempt::Done(up) => return Ok(up),
                Attempt::Refused(code, text) => bail!("upload refused ({code}): {text}"),
                Attempt::Retry(after, problem) => (after, problem),
            };
            if attempt >= self.max_attempts || started.elapsed() > self.retry_for {
                bail!(
                    "upload failed after {attempt} attempts in {:.1} s: {problem}",
                    started.elapsed().as_secs_f64()
                );
            }
            let wait = after.unwrap_or(backoff).min(self.max_wait);
            std::thread::sleep(wait + jitter(wait));
            backoff = (backoff * 2).min(Duration::from_secs(2));
        }
    }
}

/// Up to a quarter of `wait`, drawn from the clock's nanoseconds (no need for a generator).
fn jitter(wait: Duration) -> Duration {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    wait.mul_f64(f64::from(nanos % 1000) / 4000.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retry_after_and_what_is_retried() {
        assert_eq!(retry_after(Some(" 7")), Some(Duration::from_secs(7)));
        assert_eq!(retry_after(Some("Wed, 21 Oct 2015 07:28:00 GMT")), None);
        assert_eq!(retry_after(None), None);
        for c in [408, 429, 500, 503] {
            assert!(retryable(c), "{c}");
        }
        for c in [400, 401, 403, 404, 409, 413, 422] {
            assert!(!retryable(c), "{c}");
        }
        let j = jitter(Duration::from_secs(4));
        assert!(j <= Duration::from_secs(1), "{j:?}");
    }
}
