//! The `rerun` command-line tool (from `rerun-sdk`, installed by `scripts/bootstrap.sh`) driven
//! from Rust: check a recording (`rrd verify`), read back its entities and timelines
//! (`rrd print`, `rrd stats`), re-encode one (`rrd merge`), and run a headless receiver
//! (`--serve-grpc --save`) that a live sink can stream to. The tests of every crate that
//! records use it, so they check recordings with the real tool.

use std::collections::{BTreeMap, BTreeSet};
use std::net::{TcpListener, TcpStream};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::error::{Error, Result};

/// What a recording holds at one entity path, summed over its chunks.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EntityRows {
    /// Rows (log calls) at the path.
    pub rows: u64,
    /// Data columns, as `Archetype:component` (e.g. `Scalars:scalars`).
    pub columns: BTreeSet<String>,
}

/// Entity path (e.g. `/train/loss/total`) -> what it holds.
pub type Entities = BTreeMap<String, EntityRows>;

/// The `rerun` executable with a private config folder (so its analytics prompt and settings
/// stay out of `$HOME`).
#[derive(Debug, Clone)]
pub struct RerunCli {
    program: PathBuf,
    config: PathBuf,
}

fn cli_error(what: impl Into<String>, reason: impl Into<String>) -> Error {
    Error::Cli {
        what: what.into(),
        reason: reason.into(),
    }
}

impl RerunCli {
    /// `program` with its config in `config` (created on first use).
    pub fn new(program: impl Into<PathBuf>, config: impl Into<PathBuf>) -> Self {
        Self {
            program: program.into(),
            config: config.into(),
        }
    }

    /// The torch environment's `rerun`: `$STELLAR_VENV/bin/rerun`, by default
    /// `~/.cache/stellar/venv/bin/rerun` (what `scripts/bootstrap.sh` installs).
    pub fn from_venv(config: impl Into<PathBuf>) -> Result<Self> {
        let venv = std::env::var_os("STELLAR_VENV")
            .map(PathBuf::from)
            .or_else(|| {
                std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/stellar/venv"))
            })
            .ok_or_else(|| cli_error("rerun", "neither STELLAR_VENV nor HOME is set"))?;
        let program = venv.join("bin/rerun");
        if !program.is_file() {
            return Err(cli_error(
                program.display().to_string(),
                "not found; run scripts/bootstrap.sh (it installs rerun-sdk==0.36.3)",
            ));
        }
        Ok(Self::new(program, config))
    }

    /// A `rerun` command with the private config and analytics off.
    pub fn command(&self) -> Command {
        let mut c = Command::new(&self.program);
        c.env("XDG_CONFIG_HOME", &self.config)
            .env("RERUN_ANALYTICS", "0")
            .env_remove("RERUN");
        c
    }

    fn run(&self, args: &[&str], file: &Path) -> Result<Output> {
        let what = format!("rerun {} {}", args.join(" "), file.display());
        let out = self
            .command()
            .args(args)
            .arg(file)
            .output()
            .map_err(|e| cli_error(&what, e.to_string()))?;
        if !out.status.success() {
            return Err(cli_error(
                what,
                format!(
                    "{}{}",
                    String::from_utf8_lossy(&out.stdout),
                    String::from_utf8_lossy(&out.stderr)
                ),
            ));
        }
        Ok(out)
    }

    /// `rerun rrd verify FILE`: the file decodes and every chunk is well formed.
    pub fn verify(&self, file: &Path) -> Result<()> {
        self.run(&["rrd", "verify"], file).map(|_| ())
    }

    /// Every entity path of `file` with its rows and data columns (`rerun rrd print`).
    pub fn entities(&self, file: &Path) -> Result<Entities> {
        // A file still being written (a live receiver's) may end mid-chunk: read what is there.
        let what = format!("rerun rrd print {}", file.display());
        let out = self
            .command()
            .args(["rrd", "print", "--continue-on-error=true"])
            .arg(file)
            .output()
            .map_err(|e| cli_error(&what, e.to_string()))?;
        parse_print(&String::from_utf8_lossy(&out.stdout))
            .map_err(|line| cli_error(what, format!("unexpected line in its output: {line}")))
    }

    /// The views of the blueprint sent with `file`'s recording (`rerun rrd print -vvv`), in
    /// the order the file holds them.
    pub fn blueprint_views(&self, file: &Path) -> Result<Vec<BlueprintView>> {
        let out = self.run(&["rrd", "print", "-vvv"], file)?;
        parse_views(&String::from_utf8_lossy(&out.stdout)).map_err(|line| {
            cli_error(
                format!("rerun rrd print -vvv {}", file.display()),
                format!("unexpected view row: {line}"),
            )
        })
    }

    /// The timelines (indexes) of `file` (`rerun rrd stats`).
    pub fn timelines(&self, file: &Path) -> Result<BTreeSet<String>> {
        let out = self.run(&["rrd", "stats"], file)?;
        let text = String::from_utf8_lossy(&out.stdout);
        Ok(text
            .split("Num chunks per index")
            .nth(1)
            .unwrap_or("")
            .lines()
            .skip(2)
            .take_while(|l| !l.trim().is_empty())
            .filter_map(|l| l.split(':').next().map(|s| s.trim().to_string()))
            .collect())
    }

    /// Re-encodes `input` into `output` (`rerun rrd merge`): gives a file whose writer was
    /// killed (no footer) a form `verify` accepts.
    pub fn merge(&self, input: &Path, output: &Path) -> Result<()> {
        let mut args = vec!["rrd", "merge", "-o"];
        let out = output.to_string_lossy().into_owned();
        args.push(&out);
        self.run(&args, input).map(|_| ())
    }

    /// Starts a headless receiver on `127.0.0.1:port` that saves what it gets to `save`
    /// (no viewer window), and waits up to `timeout` for it to listen.
    pub fn serve_grpc(&self, port: u16, save: &Path, timeout: Duration) -> Result<Receiver> {
        let what = format!("rerun --serve-grpc --port {port} --save {}", save.display());
        let child = self
            .command()
            .args(["--serve-grpc", "--bind", "127.0.0.1", "--port"])
            .arg(port.to_string())
            .arg("--save")
            .arg(save)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            // Its own process group: the venv's `rerun` is a launcher with the real binary as
            // its child, and both must end with the receiver.
            .process_group(0)
            .spawn()
            .map_err(|e| cli_error(&what, e.to_string()))?;
        let receiver = Receiver { child, port };
        let until = Instant::now() + timeout;
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            if Instant::now() > until {
                return Err(cli_error(
                    what,
                    format!("not listening after {} s", timeout.as_secs()),
                ));
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        Ok(receiver)
    }
}

/// `rrd print` lines such as
/// `Chunk(chunk_…) with 3 rows (1.1 KiB) - /train/loss/total - data columns: [Scalars:scalars]`;
/// the offending line when one does not parse.
fn parse_print(text: &str) -> std::result::Result<Entities, String> {
    let mut map = Entities::new();
    for line in text.lines().filter(|l| l.starts_with("Chunk(")) {
        let rows: u64 = line
            .split(" with ")
            .nth(1)
            .and_then(|s| s.split(' ').next())
            .and_then(|n| n.parse().ok())
            .ok_or_else(|| line.to_string())?;
        let mut parts = line.split(" - ");
        let (Some(_), Some(path), Some(cols)) = (parts.next(), parts.next(), parts.next()) else {
            return Err(line.to_string());
        };
        let e = map.entry(path.to_string()).or_default();
        e.rows += rows;
        e.columns.extend(
            cols.trim_start_matches("data columns: [")
                .trim_end_matches(']')
                .split_whitespace()
                .map(str::to_string),
        );
    }
    Ok(map)
}

/// One view of a recording's blueprint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BlueprintView {
    /// The view class (`3D`, `TimeSeries`, `BarChart`, `Tensor`, ...).
    pub class: String,
    /// The name the viewer shows.
    pub name: String,
    /// The entity the view is rooted at.
    pub origin: String,
}

/// The cells of one `rrd print -vvv` table line (`│ │ a ┆ b ┆ c │ │`), trimmed, one-item lists
/// unwrapped.
fn table_cells(line: &str) -> Vec<&str> {
    line.trim_matches(['│', ' '])
        .split('┆')
        .map(|c| c.trim().trim_start_matches('[').trim_end_matches(']'))
        .collect()
}

/// The data rows of the `rrd print -vvv` tables whose header has the `ViewBlueprint` columns,
/// read by column name.
fn parse_views(text: &str) -> std::result::Result<Vec<BlueprintView>, String> {
    let mut views = Vec::new();
    let mut header: Vec<String> = Vec::new();
    for line in text.lines() {
        if line.starts_with("Chunk(") {
            header.clear();
            continue;
        }
        let cells = table_cells(line);
        if cells.first() == Some(&"RowId") {
            header = cells.iter().map(|c| (*c).to_string()).collect();
            continue;
        }
        let is_view = header.iter().any(|h| h == "ViewBlueprint:display_name");
        if !is_view || !cells.first().is_some_and(|c| c.starts_with("row_")) {
            continue;
        }
        let cell = |name: &str| {
            header
                .iter()
                .position(|h| h == name)
                .and_then(|i| cells.get(i))
                .map(|c| (*c).to_string())
                .ok_or_else(|| line.to_string())
        };
        views.push(BlueprintView {
            class: cell("ViewBlueprint:class_identifier")?,
            name: cell("ViewBlueprint:display_name")?,
            origin: cell("ViewBlueprint:space_origin")?,
        });
    }
    Ok(views)
}

/// A port on loopback that was free a moment ago.
pub fn free_port() -> Result<u16> {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .map_err(|e| cli_error("a free loopback port", e.to_string()))
}

/// A running headless receiver; dropping it ends its process group (TERM, then KILL).
#[derive(Debug)]
pub struct Receiver {
    child: Child,
    port: u16,
}

impl Receiver {
    /// The URL a live sink connects to.
    pub fn url(&self) -> String {
        format!("rerun+http://127.0.0.1:{}/proxy", self.port)
    }

    fn signal(&self, sig: &str) {
        let _ = Command::new("kill")
            .args([sig, "--", &format!("-{}", self.child.id())])
            .status();
    }
}

impl Drop for Receiver {
    fn drop(&mut self) {
        self.signal("-TERM");
        let until = Instant::now() + Duration::from_secs(5);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        self.signal("-KILL");
        let _ = self.child.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn print_lines_are_summed_per_entity() {
        let text = "Chunk(chunk_1) with 3 rows (1.1 KiB) - /train/loss/total - data columns: [Scalars:scalars]\n\
                    Chunk(chunk_2) with 2 rows (1.0 KiB) - /train/loss/total - data columns: [Scalars:scalars]\n\
                    Chunk(chunk_3) with 1 rows (2 KiB) - /knowledge/latents - data columns: [Points3D:positions Points3D:colors]\n\
                    some other line\n";
        let Ok(m) = parse_print(text) else {
            panic!("well-formed lines were refused")
        };
        assert_eq!(m["/train/loss/total"].rows, 5);
        assert_eq!(m["/knowledge/latents"].columns.len(), 2);
        assert!(parse_print("Chunk(x) with many rows - /a - data columns: []").is_err());
    }
}
