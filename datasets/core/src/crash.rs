//! Named crash points for kill tests.
//!
//! A crash point is a place in a long write (a dataset append, a checkpoint) where a kill would
//! leave the most interesting partial state. `crash_point("name")` does nothing unless the
//! environment variable [`CRASH_ENV`] (`STELLAR_CRASH_AT`) names that point, in which case the
//! process aborts there (`std::process::abort`: no destructors, no flushing, like a SIGKILL).
//! A test runs the writing code in a child process with the variable set, then checks what the
//! child left behind.
//!
//! The value is a comma-separated list of `name` (abort the first time the point is reached)
//! or `name@n` (abort the n-th time, counting from 1), e.g.
//! `STELLAR_CRASH_AT=lerobot-after-episode@3`.
//!
//! Points defined so far (grep for `crash_point(` to find them):
//! - `lerobot-after-episode`: the LeRobot writer has written an episode's rows to its
//!   (uncommitted) data file.
//! - `lerobot-before-commit`: every new file of a commit is written and synced, the commit
//!   point (the swap of `meta/`) is next.
//! - `lerobot-after-commit`: the commit point has passed; the old metadata is not yet removed.
//! - `train-step`: the trainer has taken an optimisation step (mid-training).
//! - `evaluate-task`: the evaluator is about to roll out one task (mid-evaluation).
//! - `ingest-before-append`: the ingestion service's writer has taken spooled (acknowledged)
//!   uploads off its queue and appended none of them yet.
//! - `ingest-before-commit`: the writer has added the uploads to the dataset writer; the commit
//!   (episodes and ingest ledger together) is next.
//! - `checkpoint-before-rename`: a checkpoint's files are written and synced into its temporary
//!   folder; renaming it into place is next (mid-checkpoint-write).

use std::collections::BTreeMap;
use std::sync::Mutex;

/// Environment variable naming the crash points to abort at.
pub const CRASH_ENV: &str = "STELLAR_CRASH_AT";

/// How often each armed point has been reached in this process.
static HITS: Mutex<BTreeMap<String, usize>> = Mutex::new(BTreeMap::new());

/// Aborts the process if [`CRASH_ENV`] arms `point` (see the module docs); otherwise returns
/// at once. Costs one environment lookup when the variable is unset.
pub fn crash_point(point: &str) {
    let Some(spec) = std::env::var_os(CRASH_ENV) else {
        return;
    };
    let spec = spec.to_string_lossy();
    for item in spec.split(',').map(str::trim) {
        let (name, nth) = match item.split_once('@') {
            Some((name, n)) => (name, n.trim().parse::<usize>().unwrap_or(1)),
            None => (item, 1),
        };
        if name != point {
            continue;
        }
        let hits = {
            let mut map = HITS.lock().unwrap_or_else(|e| e.into_inner());
            let h = map.entry(point.to_string()).or_insert(0);
            *h += 1;
            *h
        };
        if hits == nth {
            eprintln!("stellar: {CRASH_ENV} crash point `{point}` (hit {hits}): aborting");
            std::process::abort();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unarmed_points_return() {
        // The test process never sets the variable for this name.
        crash_point("stellar-data-test-point-never-armed");
    }
}
