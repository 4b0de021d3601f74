//! One run per report folder, and report files that are either old or new, never half written.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

/// The lock file's name inside `--out`.
pub const LOCK_FILE: &str = ".stellar.lock";

/// An exclusive lock on a report folder, held for the lifetime of the value (the operating
/// system releases it when the process ends, however it ends).
#[derive(Debug)]
pub struct OutLock {
    _file: File,
    path: PathBuf,
}

impl OutLock {
    /// Locks `out` (which must exist) for this process, or says which process holds it.
    pub fn acquire(out: &Path) -> anyhow::Result<Self> {
        let path = out.join(LOCK_FILE);
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| anyhow::anyhow!("opening {}: {e}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                anyhow::bail!(
                    "{}: another run (pid {}) is writing into this folder; wait for it or use \
                     another --out",
                    out.display(),
                    holder.trim()
                );
            }
            Err(TryLockError::Error(e)) => {
                anyhow::bail!("locking {}: {e}", path.display())
            }
        }
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| writeln!(file, "{}", std::process::id()))
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
        Ok(Self { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Writes `path` through `write` into a temporary file beside it, then renames it into place.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&Path) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.partial"));
    write(&tmp)?;
    std::fs::rename(&tmp, path)
        .map_err(|e| anyhow::anyhow!("renaming into {}: {e}", path.display()))
}
