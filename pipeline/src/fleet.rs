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
    /// Keep retrying a failed upload (no connection, 5xx) this long.
    pub retry_for: Duration,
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
        })
    }

    /// Uploads one recording; retries (with back-off) while the service cannot be reached or
    /// answers 5xx, gives up on a 4xx (the message says why) or after `retry_for`.
    pub fn upload(&self, bytes: &[u8]) -> anyhow::Result<Uploaded> {
        let started = Instant::now();
        let mut wait = Duration::from_millis(100);
        let mut attempt = 0;
        loop {
            attempt += 1;
            let outcome = self
                .agent
                .post(format!("{}/v1/episodes", self.base))
                .header("Authorization", format!("Bearer {}", self.token))
                .send(bytes);
            let problem = match outcome {
                Ok(mut resp) => {
                    let code = resp.status().as_u16();
                    let text = resp.body_mut().read_to_string().unwrap_or_default();
                    if code == 200 || code == 201 {
                        let v: serde_json::Value = serde_json::from_str(&text)
                            .with_context(|| format!("the service's receipt: {text}"))?;
                        return Ok(Uploaded {
                            id: v["id"].as_str().unwrap_or_default().to_string(),
                            duplicate: v["duplicate"].as_bool().unwrap_or(false),
                            attempts: attempt,
                        });
                    }
                    if (400..500).contains(&code) {
                        bail!("upload refused ({code}): {text}");
                    }
                    format!("{code}: {text}")
                }
                Err(e) => e.to_string(),
            };
            if started.elapsed() > self.retry_for {
                bail!("upload failed after {attempt} attempts: {problem}");
            }
            std::thread::sleep(wait);
            wait = (wait * 2).min(Duration::from_secs(2));
        }
    }
}
