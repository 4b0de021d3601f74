//! Authentication: one bearer token per robot and per operator, stored as its SHA-256,
//! compared in constant time, reloaded when the file changes.
//!
//! The tokens file (TOML):
//!
//! ```toml
//! # id = "sha256:" + the SHA-256 of its token, hex (`printf %s "$TOKEN" | sha256sum`)
//! [robots]
//! g1-left = "sha256:5e884898da28047151d0e56f8dc6292773603d0d6aabbdd62a11ef721d1542d8"
//! [operators]
//! alice = "sha256:..."
//! ```
//!
//! Robots upload episodes and read their own status; operators close tasks, end the stream and
//! read everyone's status ([`Role`]). Tokens are random secrets, not passwords, so an unsalted
//! fast hash is enough: it keeps the secrets off the server's disk and makes comparison
//! independent of the secret's length. No two entries may share a token.
//!
//! The file is looked at (modification time and size) on every request and read again when
//! either changed. What happens when that fails is logged, and revokes nothing silently:
//! - a file that no longer parses keeps the previous tokens in force (a bad edit does not lock
//!   the fleet out), with an error in the log naming the problem;
//! - a file that is deleted or cannot be read fails closed: no token is valid until it is back
//!   (deleting the file is how an operator revokes everything at once).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use sha2::{Digest, Sha256};
use subtle::{ConditionallySelectable, ConstantTimeEq};

use crate::error::{Error, Result, io};
use crate::log;

/// What a token may do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Role {
    /// A robot: uploads episodes, reads its own status.
    Robot,
    /// An operator: closes tasks, ends the stream, reads the whole status.
    Operator,
}

impl Role {
    /// `robot` or `operator`.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Robot => "robot",
            Role::Operator => "operator",
        }
    }

    /// The tokens file's table of this role.
    fn table(self) -> &'static str {
        match self {
            Role::Robot => "robots",
            Role::Operator => "operators",
        }
    }
}

/// Who a request authenticated as.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Principal {
    /// Robot or operator.
    pub role: Role,
    /// The id in the tokens file.
    pub id: String,
}

impl std::fmt::Display for Principal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}", self.role.as_str(), self.id)
    }
}

/// The robots and operators of a tokens file and their token hashes.
#[derive(Clone, Debug, Default)]
pub struct Tokens {
    entries: Vec<(Principal, [u8; 32])>,
}

/// Whether `id` may name a robot or an operator: 1 to 64 of `A-Z a-z 0-9 . _ -`.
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
    /// Parses a tokens file's text; errors name `path`, the table, the id and the key.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let bad = |message: String| Error::Tokens {
            path: path.to_path_buf(),
            message,
        };
        let value: toml::Table = toml::from_str(text).map_err(|e| bad(format!("not TOML: {e}")))?;
        for key in value.keys() {
            if key != "robots" && key != "operators" {
                return Err(bad(format!(
                    "unknown key `{key}` (expected `[robots]` and `[operators]` tables)"
                )));
            }
        }
        if value.is_empty() {
            return Err(bad("no `[robots]` or `[operators]` table".into()));
        }
        let mut entries: Vec<(Principal, [u8; 32])> = Vec::new();
        for role in [Role::Robot, Role::Operator] {
            let table = role.table();
            let Some(ids) = value.get(table) else {
                continue;
            };
            let ids = ids.as_table().ok_or_else(|| {
                bad(format!(
                    "`{table}` must be a table of id = \"sha256:<hex>\""
                ))
            })?;
            for (id, v) in ids {
                if !valid_robot_id(id) {
                    return Err(bad(format!(
                        "{table}.{id}: an id is 1 to 64 of A-Z a-z 0-9 . _ -"
                    )));
                }
                let hash = v
                    .as_str()
                    .and_then(|s| s.strip_prefix("sha256:"))
                    .and_then(|h| parse_hex32(&h.to_ascii_lowercase()))
                    .ok_or_else(|| {
                        bad(format!(
                            "{table}.{id}: expected \"sha256:<64 hex digits>\" (the SHA-256 of the token), got {v}"
                        ))
                    })?;
                if let Some((other, _)) = entries.iter().find(|(_, h)| *h == hash) {
                    return Err(bad(format!("{table}.{id}: the same token hash as {other}")));
                }
                entries.push((
                    Principal {
                        role,
                        id: id.clone(),
                    },
                    hash,
                ));
            }
        }
        Ok(Self { entries })
    }

    /// Number of robots and operators.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether the file lists no one.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Number of entries of `role`.
    pub fn count(&self, role: Role) -> usize {
        self.entries.iter().filter(|(p, _)| p.role == role).count()
    }

    /// The robot or operator whose token `token` is. Every hash is compared, in constant time,
    /// so the time taken says nothing about who or how much of a hash matched.
    pub fn principal_of(&self, token: &str) -> Option<&Principal> {
        let presented: [u8; 32] = Sha256::digest(token.as_bytes()).into();
        let mut found = subtle::Choice::from(0);
        let mut index = 0u64;
        for (i, (_, hash)) in self.entries.iter().enumerate() {
            let eq = presented.ct_eq(hash);
            index.conditional_assign(&(i as u64), eq);
            found |= eq;
        }
        bool::from(found).then(|| &self.entries[index as usize].0)
    }

    /// The robot whose token `token` is (an operator's token names no robot).
    pub fn robot_of(&self, token: &str) -> Option<&str> {
        self.principal_of(token)
            .filter(|p| p.role == Role::Robot)
            .map(|p| p.id.as_str())
    }
}

/// A file's modification time and size: what says it changed.
type Stamp = (SystemTime, u64);

/// What the store last saw of the file.
#[derive(Debug)]
struct Current {
    /// The stamp of the file last read or last found malformed; `None` while it is missing or
    /// unreadable.
    stamp: Option<Stamp>,
    /// The tokens in force.
    tokens: Arc<Tokens>,
}

/// A tokens file, read again whenever it changes.
#[derive(Debug)]
pub struct TokenStore {
    path: PathBuf,
    current: Mutex<Current>,
}

fn stamp(path: &Path) -> std::io::Result<Stamp> {
    let m = std::fs::metadata(path)?;
    Ok((m.modified()?, m.len()))
}

impl TokenStore {
    /// Reads the tokens file; an unreadable or malformed file is an error at start-up.
    pub fn open(path: &Path) -> Result<Self> {
        let st = stamp(path).map_err(io("reading the tokens file", path))?;
        let text = std::fs::read_to_string(path).map_err(io("reading the tokens file", path))?;
        let tokens = Tokens::parse(&text, path)?;
        Ok(Self {
            path: path.to_path_buf(),
            current: Mutex::new(Current {
                stamp: Some(st),
                tokens: Arc::new(tokens),
            }),
        })
    }

    /// The tokens in force, reading the file again first if it changed since the last look.
    pub fn tokens(&self) -> Arc<Tokens> {
        let mut cur = self.current.lock().unwrap_or_else(|e| e.into_inner());
        let read = match stamp(&self.path) {
            Ok(st) if cur.stamp == Some(st) => return Arc::clone(&cur.tokens),
            Ok(st) => std::fs::read_to_string(&self.path).map(|text| (st, text)),
            Err(e) => Err(e),
        };
        match read {
            Ok((st, text)) => match Tokens::parse(&text, &self.path) {
                Ok(tokens) => {
                    log::info(format_args!(
                        "tokens file {} reloaded: {} robot(s), {} operator(s)",
                        self.path.display(),
                        tokens.count(Role::Robot),
                        tokens.count(Role::Operator)
                    ));
                    *cur = Current {
                        stamp: Some(st),
                        tokens: Arc::new(tokens),
                    };
                }
                Err(e) => {
                    // Remember the stamp so the error is reported once per change.
                    log::error(format_args!(
                        "{e}; keeping the previous tokens ({} entries) until the file parses",
                        cur.tokens.len()
                    ));
                    cur.stamp = Some(st);
                }
            },
            Err(e) => {
                // Fail closed: a deleted file revokes every token, an unreadable one cannot be
                // trusted to still list them. Reported once, until the file is back.
                if cur.stamp.is_some() || !cur.tokens.is_empty() {
                    log::error(format_args!(
                        "tokens file {} cannot be read ({e}): every token is refused until it is back",
                        self.path.display()
                    ));
                }
                *cur = Current {
                    stamp: None,
                    tokens: Arc::new(Tokens::default()),
                };
            }
        }
        Arc::clone(&cur.tokens)
    }

    /// Who a request's `Authorization` header value authenticates, if anyone. The scheme is
    /// matched case-insensitively (`Bearer`, `bearer`, ...), as RFC 9110 says.
    pub fn authenticate(&self, authorization: Option<&str>) -> Option<Principal> {
        let (scheme, token) = authorization?.trim().split_once(' ')?;
        if !scheme.eq_ignore_ascii_case("bearer") {
            return None;
        }
        let token = token.trim();
        if token.is_empty() {
            return None;
        }
        self.tokens().principal_of(token).cloned()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn who(store: &TokenStore, header: &str) -> Option<String> {
        store.authenticate(Some(header)).map(|p| p.to_string())
    }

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
    fn operators_have_their_own_table_and_role() {
        let text = format!(
            "[robots]\nr1 = \"{}\"\n[operators]\nalice = \"{}\"\n",
            hash_token("alpha"),
            hash_token("ops")
        );
        let t = Tokens::parse(&text, Path::new("tokens.toml")).unwrap();
        assert_eq!(
            t.principal_of("ops"),
            Some(&Principal {
                role: Role::Operator,
                id: "alice".into()
            })
        );
        assert_eq!(t.principal_of("alpha").unwrap().role, Role::Robot);
        // An operator's token names no robot.
        assert_eq!(t.robot_of("ops"), None);
        assert_eq!((t.count(Role::Robot), t.count(Role::Operator)), (1, 1));
        // Operators only is a valid file; a token shared across the tables is not.
        assert!(
            Tokens::parse(
                &format!("[operators]\nalice = \"{}\"\n", hash_token("ops")),
                Path::new("t")
            )
            .is_ok()
        );
        let h = hash_token("same");
        let e = Tokens::parse(
            &format!("[robots]\nr1 = \"{h}\"\n[operators]\nalice = \"{h}\"\n"),
            Path::new("t"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("operators.alice") && e.contains("robot r1"),
            "{e}"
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
        assert!(e.contains("an id is"), "{e}");
        let e = Tokens::parse("robots = 3\n", p).unwrap_err().to_string();
        assert!(e.contains("table"), "{e}");
        let e = Tokens::parse("", p).unwrap_err().to_string();
        assert!(e.contains("no `[robots]`"), "{e}");
        let e = Tokens::parse("[admins]\n", p).unwrap_err().to_string();
        assert!(e.contains("unknown key `admins`"), "{e}");
        let h = hash_token("same");
        let e = Tokens::parse(&format!("[robots]\na = \"{h}\"\nb = \"{h}\"\n"), p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("robots.b"), "{e}");
    }

    #[test]
    fn the_bearer_scheme_is_case_insensitive() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tokens.toml");
        std::fs::write(&path, format!("[robots]\nr1 = \"{}\"\n", hash_token("one"))).unwrap();
        let store = TokenStore::open(&path).unwrap();
        for header in ["Bearer one", "bearer one", "BEARER one", "  Bearer   one  "] {
            assert_eq!(who(&store, header).as_deref(), Some("robot r1"), "{header}");
        }
        for header in ["Basic one", "Bearerone", "Bearer ", "one", "Bearer two"] {
            assert_eq!(who(&store, header), None, "{header}");
        }
    }

    #[test]
    fn store_reloads_on_change_and_keeps_tokens_over_a_bad_edit() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tokens.toml");
        std::fs::write(&path, format!("[robots]\nr1 = \"{}\"\n", hash_token("one"))).unwrap();
        let store = TokenStore::open(&path).unwrap();
        assert_eq!(who(&store, "Bearer one").as_deref(), Some("robot r1"));
        assert_eq!(store.authenticate(Some("one")), None);
        assert_eq!(store.authenticate(None), None);
        // A longer file: the size changes even where the clock's resolution hides the edit.
        std::fs::write(
            &path,
            format!("[robots]\nrobot-two = \"{}\"\n", hash_token("two")),
        )
        .unwrap();
        assert_eq!(who(&store, "Bearer one"), None);
        assert_eq!(
            who(&store, "Bearer two").as_deref(),
            Some("robot robot-two")
        );
        std::fs::write(&path, "[robots\n").unwrap();
        assert_eq!(
            who(&store, "Bearer two").as_deref(),
            Some("robot robot-two")
        );
    }

    #[test]
    fn a_deleted_tokens_file_revokes_every_token_until_it_is_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tokens.toml");
        let text = format!(
            "[robots]\nr1 = \"{}\"\n[operators]\nops = \"{}\"\n",
            hash_token("one"),
            hash_token("admin")
        );
        std::fs::write(&path, &text).unwrap();
        let store = TokenStore::open(&path).unwrap();
        assert!(who(&store, "Bearer admin").is_some());
        std::fs::remove_file(&path).unwrap();
        assert_eq!(who(&store, "Bearer one"), None);
        assert_eq!(who(&store, "Bearer admin"), None);
        assert!(store.tokens().is_empty());
        // Back again: the tokens it lists are valid again.
        std::fs::write(&path, &text).unwrap();
        assert_eq!(who(&store, "Bearer one").as_deref(), Some("robot r1"));
        assert_eq!(who(&store, "Bearer admin").as_deref(), Some("operator ops"));
        // A file that parses no more keeps them (the bad edit is logged), a deleted one does not.
        std::fs::write(&path, "not toml [").unwrap();
        assert!(who(&store, "Bearer one").is_some());
        std::fs::remove_file(&path).unwrap();
        assert_eq!(who(&store, "Bearer one"), None);
    }
}
