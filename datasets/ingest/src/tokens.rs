//! Robot authentication: one bearer token per robot, stored as its SHA-256, compared in constant
//! time, reloaded when the file changes.
//!
//! The tokens file (TOML):
//!
//! ```toml
//! # robot id = "sha256:" + the SHA-256 of its token, hex (`printf %s "$TOKEN" | sha256sum`)
//! [robots]
//! g1-left = "sha256:5e884898da28047151d0e56f8dc6292773603d0d6aabbdd62a11ef721d1542d8"
//! ```
//!
//! Tokens are random secrets, not passwords, so an unsalted fast hash is enough: it keeps the
//! secrets off the server's disk and makes comparison independent of the secret's length. The
//! file is looked at (modification time and size) on every request and read again when either
//! changed; a file that no longer parses is reported and the previous tokens stay in force, so
//! a bad edit does not lock the fleet out.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use sha2::{Digest, Sha256};
use subtle::{ConditionallySelectable, ConstantTimeEq};

use crate::error::{Error, Result, io};

/// The robots of a tokens file and their token hashes.
#[derive(Clone, Debug, Default)]
pub struct Tokens {
    robots: Vec<(String, [u8; 32])>,
}

/// Whether `id` may name a robot: 1 to 64 of `A-Z a-z 0-9 . _ -`.
pub fn valid_robot_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// The SHA-256 of a token, as the tokens file writes it (`sha256:<hex>`).
pub fn hash_token(token: &str) -> String {
    format!("sha256:{}", crate::spool::content_id(token.as_bytes()))
}

fn parse_hex32(s: &str) -> Option<[u8; 32]> {
    if s.len() != 64 {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, chunk) in s.as_bytes().chunks(2).enumerate() {
        let text = std::str::from_utf8(chunk).ok()?;
        out[i] = u8::from_str_radix(text, 16).ok()?;
    }
    Some(out)
}

impl Tokens {
    /// Parses a tokens file's text; errors name `path`, the robot and the key.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let bad = |message: String| Error::Tokens {
            path: path.to_path_buf(),
            message,
        };
        let value: toml::Table = toml::from_str(text).map_err(|e| bad(format!("not TOML: {e}")))?;
        for key in value.keys() {
            if key != "robots" {
                return Err(bad(format!(
                    "unknown key `{key}` (expected a `[robots]` table)"
                )));
            }
        }
        let Some(robots) = value.get("robots") else {
            return Err(bad("no `[robots]` table".into()));
        };
        let robots = robots
            .as_table()
            .ok_or_else(|| bad("`robots` must be a table of robot id = \"sha256:<hex>\"".into()))?;
        let mut out = Vec::new();
        for (id, v) in robots {
            if !valid_robot_id(id) {
                return Err(bad(format!(
                    "robots.{id}: a robot id is 1 to 64 of A-Z a-z 0-9 . _ -"
                )));
            }
            let hash = v
                .as_str()
                .and_then(|s| s.strip_prefix("sha256:"))
                .and_then(|h| parse_hex32(&h.to_ascii_lowercase()))
                .ok_or_else(|| {
                    bad(format!(
                        "robots.{id}: expected \"sha256:<64 hex digits>\" (the SHA-256 of the robot's token), got {v}"
                    ))
                })?;
            if out.iter().any(|(_, h)| *h == hash) {
                return Err(bad(format!(
                    "robots.{id}: the same token hash as another robot"
                )));
            }
            out.push((id.clone(), hash));
        }
        Ok(Self { robots: out })
    }

    /// Number of robots.
    pub fn len(&self) -> usize {
        self.robots.len()
    }

    /// Whether the file lists no robot.
    pub fn is_empty(&self) -> bool {
        self.robots.is_empty()
    }

    /// The robot whose token `token` is. Every robot's hash is compared, in constant time, so
    /// the time taken says nothing about which robot or how much of a hash matched.
    pub fn robot_of(&self, token: &str) -> Option<&str> {
        let presented: [u8; 32] = Sha256::digest(token.as_bytes()).into();
        let mut found = subtle::Choice::from(0);
        let mut index = 0u64;
        for (i, (_, hash)) in self.robots.iter().enumerate() {
            let eq = presented.ct_eq(hash);
            index.conditional_assign(&(i as u64), eq);
            found |= eq;
        }
        bool::from(found).then(|| self.robots[index as usize].0.as_str())
    }
}

/// A file's modification time and size: what says it changed.
type Stamp = (SystemTime, u64);

/// A tokens file, read again whenever it changes.
#[derive(Debug)]
pub struct TokenStore {
    path: PathBuf,
    /// The stamp of the file last read (or last found unreadable) and the tokens in force.
    current: Mutex<(Option<Stamp>, Arc<Tokens>)>,
}

fn stamp(path: &Path) -> Result<Stamp> {
    let m = std::fs::metadata(path).map_err(io("reading the tokens file", path))?;
    let modified = m
        .modified()
        .map_err(io("reading the tokens file's time", path))?;
    Ok((modified, m.len()))
}

impl TokenStore {
    /// Reads the tokens file; an unreadable or malformed file is an error at start-up.
    pub fn open(path: &Path) -> Result<Self> {
        let st = stamp(path)?;
        let text = std::fs::read_to_string(path).map_err(io("reading the tokens file", path))?;
        let tokens = Tokens::parse(&text, path)?;
        Ok(Self {
            path: path.to_path_buf(),
            current: Mutex::new((Some(st), Arc::new(tokens))),
        })
    }

    /// The tokens in force, reading the file again first if it changed since the last look.
    pub fn tokens(&self) -> Arc<Tokens> {
        let mut cur = self.current.lock().unwrap_or_else(|e| e.into_inner());
        let now = stamp(&self.path).ok();
        if now.is_some() && now != cur.0 {
            match std::fs::read_to_string(&self.path)
                .map_err(io("reading the tokens file", &self.path))
                .and_then(|text| Tokens::parse(&text, &self.path))
            {
                Ok(tokens) => {
                    tracing::info!(robots = tokens.len(), "tokens file reloaded");
                    *cur = (now, Arc::new(tokens));
                }
                Err(e) => {
                    // Remember the stamp so the error is reported once per change.
                    tracing::error!("{e}; keeping the previous tokens");
                    cur.0 = now;
                }
            }
        }
        Arc::clone(&cur.1)
    }

    /// The robot a request's `Authorization` header value authenticates, if any.
    pub fn authenticate(&self, authorization: Option<&str>) -> Option<String> {
        let token = authorization?.strip_prefix("Bearer ")?.trim();
        if token.is_empty() {
            return None;
        }
        self.tokens().robot_of(token).map(str::to_string)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn tokens_authenticate_their_robot_only() {
        let text = format!(
            "[robots]\nr1 = \"{}\"\nr2 = \"{}\"\n",
            hash_token("alpha"),
            hash_token("beta")
        );
        let t = Tokens::parse(&text, Path::new("tokens.toml")).unwrap();
        assert_eq!(t.robot_of("alpha"), Some("r1"));
        assert_eq!(t.robot_of("beta"), Some("r2"));
        assert_eq!(t.robot_of("gamma"), None);
        assert_eq!(t.robot_of(""), None);
        // sha256("password"), the well-known vector: the hash format is plain SHA-256.
        assert_eq!(
            hash_token("password"),
            "sha256:5e884898da28047151d0e56f8dc6292773603d0d6aabbdd62a11ef721d1542d8"
        );
    }

    #[test]
    fn malformed_files_name_the_robot() {
        let p = Path::new("tokens.toml");
        let e = Tokens::parse("[robots]\nr1 = \"md5:00\"\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("tokens.toml") && e.contains("robots.r1"), "{e}");
        let e = Tokens::parse("[robots]\n\"bad id\" = \"x\"\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("robot id"), "{e}");
        let e = Tokens::parse("robots = 3\n", p).unwrap_err().to_string();
        assert!(e.contains("table"), "{e}");
        let h = hash_token("same");
        let e = Tokens::parse(&format!("[robots]\na = \"{h}\"\nb = \"{h}\"\n"), p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("robots.b"), "{e}");
    }

    #[test]
    fn store_reloads_on_change_and_keeps_tokens_over_a_bad_edit() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tokens.toml");
        std::fs::write(&path, format!("[robots]\nr1 = \"{}\"\n", hash_token("one"))).unwrap();
        let store = TokenStore::open(&path).unwrap();
        assert_eq!(
            store.authenticate(Some("Bearer one")).as_deref(),
            Some("r1")
        );
        assert_eq!(store.authenticate(Some("one")), None);
        assert_eq!(store.authenticate(None), None);
        // A longer file: the size changes even where the clock's resolution hides the edit.
        std::fs::write(
            &path,
            format!("[robots]\nrobot-two = \"{}\"\n", hash_token("two")),
        )
        .unwrap();
        assert_eq!(store.authenticate(Some("Bearer one")), None);
        assert_eq!(
            store.authenticate(Some("Bearer two")).as_deref(),
            Some("robot-two")
        );
        std::fs::write(&path, "[robots\n").unwrap();
        assert_eq!(
            store.authenticate(Some("Bearer two")).as_deref(),
            Some("robot-two")
        );
    }
}
