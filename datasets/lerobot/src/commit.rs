//! The writer's commit protocol: how new episodes become visible to readers all at once.
//!
//! What readers look at: Stellar's reader and LeRobot's loader both start from
//! `meta/info.json` and read `meta/tasks.parquet`, every `meta/episodes/chunk-*/file-*.parquet`
//! and `meta/stats.json`; Stellar's reader opens only the data files the episode table names,
//! LeRobot's loader concatenates every `data/*/*.parquet` and serves `info.json`'s
//! `total_frames` rows of it (and the episodes of `total_episodes`).
//!
//! A commit therefore goes:
//! 1. the new data files, written as `file-NNN.parquet.stellar-tmp` (no reader globs that),
//!    are synced and renamed to their final names, at file indices after every file the
//!    committed episode table names: complete files that no committed episode refers to, whose
//!    rows sort after every committed row (LeRobot's loader serves only the first
//!    `total_frames`);
//! 2. a complete new metadata folder is built beside the old one, `meta.stellar-next/`: the old
//!    folder's files hard-linked (copied where links fail), plus the new episode-metadata file,
//!    `tasks.parquet`, `stats.json` and `info.json`, all synced;
//! 3. **the commit point**: `meta.stellar-next` and `meta` are exchanged in one
//!    `renameat2(RENAME_EXCHANGE)` (the first commit of a new dataset renames it into place);
//!    the old metadata, now under `meta.stellar-next`, is removed.
//!
//! A kill before step 3 leaves the committed dataset as it was plus files no reader uses; the
//! next [`crate::LeRobotWriter::append`] removes them (`recover`, `remove_data_leftovers`).
//! Where the file system cannot exchange (not Linux, or `EINVAL`), step 3 is two renames
//! (`meta` -> `meta.stellar-prev`, `meta.stellar-next` -> `meta`): for that instant `meta/` is
//! absent, and a kill there is rolled back by the next append.

use std::fs::File;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::keys;
use crate::meta_write::io;

/// The metadata folder being built for the next commit (or, after a commit, the old one).
pub(crate) const STAGING_DIR: &str = "meta.stellar-next";
/// The old metadata folder during a two-rename commit.
pub(crate) const PREVIOUS_DIR: &str = "meta.stellar-prev";
/// Suffix of data files not yet committed.
pub(crate) const TMP_SUFFIX: &str = ".stellar-tmp";

/// Syncs a file or folder to disk (folders: their entries, after renames and creations).
pub(crate) fn sync_path(path: &Path) -> Result<()> {
    File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(io("syncing to disk", path))
}

/// Syncs every folder under (and including) `dir`.
fn sync_tree(dir: &Path) -> Result<()> {
    for entry in std::fs::read_dir(dir).map_err(io("listing folder", dir))? {
        let path = entry.map_err(io("listing folder", dir))?.path();
        if path.is_dir() {
            sync_tree(&path)?;
        }
    }
    sync_path(dir)
}

/// Locks the dataset folder against a second writer for the life of the returned handle
/// (an advisory `flock` on the folder itself, so nothing is added to the dataset).
pub(crate) fn lock_root(root: &Path) -> Result<File> {
    let f = File::open(root).map_err(io("opening dataset folder", root))?;
    // A lock just released can linger for a moment in a child process forked (by any thread)
    // while it was held, until that child's exec closes the descriptor: retry briefly.
    for attempt in 0.. {
        match f.try_lock() {
            Ok(()) => return Ok(f),
            Err(std::fs::TryLockError::WouldBlock) if attempt < 100 => {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            Err(std::fs::TryLockError::WouldBlock) => break,
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(Error::Io {
                    action: "locking dataset folder",
                    path: root.to_path_buf(),
                    source: e,
                });
            }
        }
    }
    Err(Error::format(
        root,
        "another writer has this dataset open (the folder is locked)",
    ))
}

/// Mirrors the tree `src` into `dst` with hard links (copies where linking fails), skipping
/// the relative paths in `skip`.
fn mirror(src: &Path, dst: &Path, rel: &Path, skip: &[PathBuf]) -> Result<()> {
    std::fs::create_dir_all(dst).map_err(io("creating folder", dst))?;
    for entry in std::fs::read_dir(src).map_err(io("listing folder", src))? {
        let entry = entry.map_err(io("listing folder", src))?;
        let from = entry.path();
        let rel = rel.join(entry.file_name());
        if skip.contains(&rel) {
            continue;
        }
        let to = dst.join(entry.file_name());
        if from.is_dir() {
            mirror(&from, &to, &rel, skip)?;
        } else if std::fs::hard_link(&from, &to).is_err() {
            std::fs::copy(&from, &to).map_err(io("copying metadata file", &from))?;
            sync_path(&to)?;
        }
    }
    Ok(())
}

/// Starts the staging folder of a commit: removes any leftover, mirrors the committed `meta/`
/// (if any) without the files in `replaced` (paths relative to `meta/`), and returns it.
pub(crate) fn begin_staging(root: &Path, replaced: &[PathBuf]) -> Result<PathBuf> {
    let staging = root.join(STAGING_DIR);
    remove_tree(&staging)?;
    let meta = root.join("meta");
    if meta.is_dir() {
        mirror(&meta, &staging, Path::new(""), replaced)?;
    } else {
        std::fs::create_dir_all(&staging).map_err(io("creating folder", &staging))?;
    }
    Ok(staging)
}

/// The commit point: publishes the staging folder as `meta/` (see the module docs).
pub(crate) fn publish_staging(root: &Path) -> Result<()> {
    let staging = root.join(STAGING_DIR);
    let meta = root.join("meta");
    sync_tree(&staging)?;
    stellar_data::crash_point("lerobot-before-commit");
    if !meta.exists() {
        std::fs::rename(&staging, &meta).map_err(io("publishing metadata", &meta))?;
    } else if !exchange(&staging, &meta)? {
        let prev = root.join(PREVIOUS_DIR);
        remove_tree(&prev)?;
        std::fs::rename(&meta, &prev).map_err(io("moving old metadata aside", &meta))?;
        std::fs::rename(&staging, &meta).map_err(io("publishing metadata", &meta))?;
        sync_path(root)?;
        remove_tree(&prev)?;
    }
    sync_path(root)?;
    stellar_data::crash_point("lerobot-after-commit");
    // The old metadata (now under the staging name) is garbage; a failure to remove it is
    // harmless (no reader looks there) and the next commit retries.
    let _ = remove_tree(&staging);
    Ok(())
}

/// Atomically exchanges two folders; `Ok(false)` where the platform or file system cannot.
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> Result<bool> {
    use rustix::fs::{CWD, RenameFlags, renameat_with};
    match renameat_with(CWD, a, CWD, b, RenameFlags::EXCHANGE) {
        Ok(()) => Ok(true),
        Err(e) if e == rustix::io::Errno::INVAL || e == rustix::io::Errno::NOSYS => Ok(false),
        Err(e) => Err(Error::Io {
            action: "exchanging metadata folders",
            path: b.to_path_buf(),
            source: e.into(),
        }),
    }
}

/// Atomically exchanges two folders; `Ok(false)` where the platform or file system cannot.
#[cfg(not(target_os = "linux"))]
fn exchange(_a: &Path, _b: &Path) -> Result<bool> {
    Ok(false)
}

fn remove_tree(path: &Path) -> Result<()> {
    match std::fs::remove_dir_all(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(Error::Io {
            action: "removing leftover folder",
            path: path.to_path_buf(),
            source: e,
        }),
    }
}

/// Undoes what an interrupted commit left in the metadata: restores `meta/` from
/// `meta.stellar-prev` when a two-rename commit was cut between its renames, and removes the
/// staging folder (an unpublished commit, or the old metadata of a published one).
pub(crate) fn recover(root: &Path) -> Result<()> {
    let meta = root.join("meta");
    let prev = root.join(PREVIOUS_DIR);
    if !meta.exists() && prev.is_dir() {
        std::fs::rename(&prev, &meta).map_err(io("restoring metadata", &prev))?;
        sync_path(root)?;
    }
    remove_tree(&prev)?;
    remove_tree(&root.join(STAGING_DIR))
}

/// (chunk, file) of a `<dir>/chunk-CCC/file-FFF.parquet[.stellar-tmp]` path (data and episode
/// metadata files are named alike), and whether it is a temporary file.
pub(crate) fn data_file_index(path: &Path) -> Option<(usize, usize, bool)> {
    let name = path.file_name()?.to_str()?;
    let (stem, tmp) = match name.strip_suffix(TMP_SUFFIX) {
        Some(s) => (s, true),
        None => (name, false),
    };
    let file = stem
        .strip_prefix("file-")?
        .strip_suffix(".parquet")?
        .parse()
        .ok()?;
    let chunk = path
        .parent()?
        .file_name()?
        .to_str()?
        .strip_prefix("chunk-")?
        .parse()
        .ok()?;
    Some((chunk, file, tmp))
}

/// Removes the data files an interrupted append left: every temporary data file, and every
/// data file after `last`, the last (chunk, file) the committed episode table names (`None`:
/// it names none). No committed episode refers to any of them.
pub(crate) fn remove_data_leftovers(root: &Path, last: Option<(usize, usize)>) -> Result<()> {
    let data = root.join(keys::DATA_PATH_V30.split('/').next().unwrap_or("data"));
    if !data.is_dir() {
        return Ok(());
    }
    for chunk in std::fs::read_dir(&data).map_err(io("listing data folder", &data))? {
        let chunk = chunk.map_err(io("listing data folder", &data))?.path();
        if !chunk.is_dir() {
            continue;
        }
        for f in std::fs::read_dir(&chunk).map_err(io("listing data folder", &chunk))? {
            let f = f.map_err(io("listing data folder", &chunk))?.path();
            let Some((c, i, tmp)) = data_file_index(&f) else {
                continue;
            };
            if tmp || last.is_none_or(|l| (c, i) > l) {
                std::fs::remove_file(&f).map_err(io("removing uncommitted data file", &f))?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn data_file_names_parse() {
        let p = Path::new("/x/data/chunk-002/file-017.parquet");
        assert_eq!(data_file_index(p), Some((2, 17, false)));
        let t = Path::new("/x/data/chunk-000/file-003.parquet.stellar-tmp");
        assert_eq!(data_file_index(t), Some((0, 3, true)));
        assert_eq!(
            data_file_index(Path::new("/x/data/chunk-000/notes.txt")),
            None
        );
    }

    #[test]
    fn exchange_swaps_folders_or_reports_it_cannot() -> Result<()> {
        let dir = tempfile::tempdir().map_err(io("tempdir", Path::new("/tmp")))?;
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        for (d, name) in [(&a, "in-a"), (&b, "in-b")] {
            std::fs::create_dir(d).map_err(io("mkdir", d))?;
            std::fs::write(d.join(name), "x").map_err(io("write", d))?;
        }
        if exchange(&a, &b)? {
            assert!(a.join("in-b").exists() && b.join("in-a").exists());
        }
        Ok(())
    }
}
