//! Where a recording goes: an `.rrd` file or a live viewer / server over gRPC.

use std::fmt;
use std::path::PathBuf;

use crate::error::{Error, Result};

/// The viewer's default gRPC address (`rerun` with no arguments listens there).
pub const DEFAULT_VIEWER_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// A sink target, as `--rerun` spells it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SinkTarget {
    /// An `.rrd` file (written as the run goes, footer on close).
    File(PathBuf),
    /// A Rerun gRPC proxy URL, e.g. [`DEFAULT_VIEWER_URL`].
    Grpc(String),
}

impl SinkTarget {
    /// `rerun://`, `rerun+http://` and `rerun+https://` URLs stream live; anything else is a
    /// path that must end in `.rrd`.
    pub fn parse(s: &str) -> Result<Self> {
        let refuse = |reason: &str| Error::Target {
            target: s.to_string(),
            reason: reason.to_string(),
        };
        if s.trim().is_empty() {
            return Err(refuse("empty; give an .rrd path or a rerun+http:// URL"));
        }
        if ["rerun://", "rerun+http://", "rerun+https://"]
            .iter()
            .any(|p| s.starts_with(p))
        {
            if !s.trim_end_matches('/').ends_with("/proxy") {
                return Err(refuse(&format!(
                    "a live viewer URL ends in /proxy, e.g. {DEFAULT_VIEWER_URL}"
                )));
            }
            return Ok(Self::Grpc(s.to_string()));
        }
        if s.contains("://") {
            return Err(refuse(&format!(
                "not a Rerun URL (use rerun+http://HOST:PORT/proxy, e.g. {DEFAULT_VIEWER_URL})"
            )));
        }
        let path = PathBuf::from(s);
        if path.extension().and_then(|e| e.to_str()) != Some("rrd") {
            return Err(refuse("a recording file must end in .rrd"));
        }
        Ok(Self::File(path))
    }

    /// For a live target, whether something accepts connections at its host and port within
    /// `timeout` (a viewer that is not running shows up here, before the run, rather than as a
    /// flush error at its end). Files are always reachable.
    pub fn reachable(&self, timeout: std::time::Duration) -> bool {
        let Self::Grpc(url) = self else { return true };
        let authority = url
            .split_once("://")
            .map_or(url.as_str(), |(_, rest)| rest)
            .split('/')
            .next()
            .unwrap_or_default();
        let default_port = if url.starts_with("rerun+https://") {
            443
        } else {
            9876
        };
        let with_port = if authority
            .rsplit_once(':')
            .is_some_and(|(_, p)| p.parse::<u16>().is_ok())
        {
            authority.to_string()
        } else {
            format!("{authority}:{default_port}")
        };
        use std::net::ToSocketAddrs;
        with_port.to_socket_addrs().is_ok_and(|mut addrs| {
            addrs.any(|a| std::net::TcpStream::connect_timeout(&a, timeout).is_ok())
        })
    }
}

impl fmt::Display for SinkTarget {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::File(p) => write!(f, "{}", p.display()),
            Self::Grpc(u) => f.write_str(u),
        }
    }
}

impl std::str::FromStr for SinkTarget {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        Self::parse(s)
    }
}
