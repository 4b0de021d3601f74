//! Where the environment server's pieces are, with no environment variables but `HOME`: the
//! Python of each backend in Stellar's cache folder, and the server's own scripts, shipped
//! inside the binary and written to the cache when a server starts. Each environment variable
//! still overrides its piece.

use std::path::{Path, PathBuf};

/// Environment variable overriding the server script path.
pub const SERVER_ENV: &str = "STELLAR_SIM_SERVER";
/// Environment variable naming the project's Python environment (default: the one
/// `scripts/bootstrap.sh` installs, `venv` in the cache folder, [`cache_dir`]).
pub const VENV_ENV: &str = "STELLAR_VENV";
/// Environment variable naming the LIBERO backend's Python interpreter (default: the one
/// `scripts/libero-env.sh` installs, `libero-venv/bin/python` in the cache folder).
pub const LIBERO_PYTHON_ENV: &str = "STELLAR_LIBERO_PYTHON";
/// Environment variable overriding Stellar's cache folder.
pub const CACHE_ENV: &str = "STELLAR_CACHE";

/// The server's script, the one the interpreter runs.
const SERVER_SCRIPT: &str = "stellar_sim_server.py";

/// The server's files (`python/` of this crate, byte for byte), shipped inside the binary so
/// that it runs without the checkout it was built in.
const SHIPPED: [(&str, &str); 8] = [
    (
        SERVER_SCRIPT,
        include_str!("../python/stellar_sim_server.py"),
    ),
    ("backend.py", include_str!("../python/backend.py")),
    (
        "metaworld_backend.py",
        include_str!("../python/metaworld_backend.py"),
    ),
    (
        "metaworld_tasks.py",
        include_str!("../python/metaworld_tasks.py"),
    ),
    (
        "metaworld_tasks.json",
        include_str!("../python/metaworld_tasks.json"),
    ),
    (
        "libero_backend.py",
        include_str!("../python/libero_backend.py"),
    ),
    ("libero_tasks.py", include_str!("../python/libero_tasks.py")),
    (
        "libero_tasks.json",
        include_str!("../python/libero_tasks.json"),
    ),
];

/// Stellar's cache folder: `$STELLAR_CACHE`, else `$XDG_CACHE_HOME/stellar`, else
/// `~/.cache/stellar` (where `scripts/bootstrap.sh` and `scripts/libero-env.sh` install the
/// Python environments), else `.cache/stellar` in the current folder.
pub fn cache_dir() -> PathBuf {
    let set = |name: &str| std::env::var_os(name).filter(|v| !v.is_empty());
    set(CACHE_ENV)
        .map(PathBuf::from)
        .or_else(|| set("XDG_CACHE_HOME").map(|c| PathBuf::from(c).join("stellar")))
        .or_else(|| set("HOME").map(|h| PathBuf::from(h).join(".cache").join("stellar")))
        .unwrap_or_else(|| PathBuf::from(".cache/stellar"))
}

/// The Meta-World server's Python: `$STELLAR_VENV/bin/python`, else `venv/bin/python` in the
/// cache folder ([`cache_dir`]), where `scripts/bootstrap.sh` creates it. When it is not there,
/// starting a server says so and names that command.
pub fn default_python() -> PathBuf {
    std::env::var_os(VENV_ENV)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| cache_dir().join("venv"))
        .join("bin")
        .join("python")
}

/// `$STELLAR_LIBERO_PYTHON`, else `libero-venv/bin/python` in the cache folder
/// ([`cache_dir`]), where `scripts/libero-env.sh` installs it; LIBERO's pins clash with
/// Meta-World's, so it has an environment of its own.
pub fn default_libero_python() -> PathBuf {
    if let Some(p) = std::env::var_os(LIBERO_PYTHON_ENV).filter(|v| !v.is_empty()) {
        return PathBuf::from(p);
    }
    cache_dir().join("libero-venv").join("bin").join("python")
}

/// `$STELLAR_SIM_SERVER`, else the server shipped inside the binary
/// ([`shipped_server_dir`]; written there when a server starts, [`ensure_shipped`]).
pub fn default_script() -> PathBuf {
    if let Some(v) = std::env::var_os(SERVER_ENV).filter(|v| !v.is_empty()) {
        return PathBuf::from(v);
    }
    shipped_server_dir().join(SERVER_SCRIPT)
}

/// Where the shipped server's files go: `sim-server/<hash of the files>/` in the cache folder,
/// so binaries of different versions never share (or overwrite) one copy.
pub fn shipped_server_dir() -> PathBuf {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for (name, text) in SHIPPED {
        for b in name.bytes().chain([0]).chain(text.bytes()).chain([0]) {
            hash = (hash ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    cache_dir().join("sim-server").join(format!("{hash:016x}"))
}

/// When `script` is the shipped server's ([`default_script`] without `$STELLAR_SIM_SERVER`),
/// writes the files that are not there yet, each under a temporary name and then renamed, so
/// servers that start side by side never read half a file. Returns whether `script` is the
/// shipped one.
pub fn ensure_shipped(script: &Path) -> std::io::Result<bool> {
    let dir = shipped_server_dir();
    if script != dir.join(SERVER_SCRIPT) {
        return Ok(false);
    }
    std::fs::create_dir_all(&dir)?;
    for (name, text) in SHIPPED {
        let path = dir.join(name);
        if path.is_file() {
            continue;
        }
        let tmp = dir.join(format!(
            ".{name}.{}.{:?}.tmp",
            std::process::id(),
            std::thread::current().id()
        ));
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, &path)?;
    }
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_files_are_the_crates_python_files() {
        let here = Path::new(env!("CARGO_MANIFEST_DIR")).join("python");
        for (name, text) in SHIPPED {
            let on_disk = std::fs::read_to_string(here.join(name)).unwrap_or_default();
            assert!(on_disk == text, "{name} differs from python/{name}");
        }
    }
}
