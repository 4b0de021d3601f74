//! A run's training losses, step by step, as CSV (`losses_<variant>_seed<seed>.csv` beside
//! its R file): written as the steps are taken, cut back to a checkpoint when a run resumes,
//! read back for the loss-curve picture.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// The header of a loss log; the columns of [`LossRow`], in order.
pub const LOSS_HEADER: &str = "stage,task,step,total,sm,bal,recon_lang,recon_obs,kl,components";

/// One optimisation step's losses.
#[derive(Debug, Clone, PartialEq)]
pub struct LossRow {
    /// Position of the task in the run (0-based).
    pub stage: usize,
    /// Dataset index of the task.
    pub task: usize,
    /// Step within the task (0-based).
    pub step: usize,
    /// L_total.
    pub total: f64,
    /// Score matching L_SM.
    pub sm: f64,
    /// Load balancing L_bal.
    pub bal: f64,
    /// Language reconstruction.
    pub recon_lang: f64,
    /// Observation reconstruction.
    pub recon_obs: f64,
    /// Knowledge-space KL.
    pub kl: f64,
    /// Knowledge components after the step (None without a knowledge space).
    pub components: Option<usize>,
}

impl LossRow {
    fn to_line(&self) -> String {
        // `{}` prints the shortest text that reads back as the same f64.
        format!(
            "{},{},{},{},{},{},{},{},{},{}\n",
            self.stage,
            self.task,
            self.step,
            self.total,
            self.sm,
            self.bal,
            self.recon_lang,
            self.recon_obs,
            self.kl,
            self.components.map_or(String::new(), |k| k.to_string())
        )
    }

    fn parse(line: &str) -> std::result::Result<Self, String> {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != 10 {
            return Err(format!("{} cells, not 10", cells.len()));
        }
        let int = |i: usize, name: &str| {
            cells[i]
                .parse::<usize>()
                .map_err(|e| format!("`{name}` = {:?}: {e}", cells[i]))
        };
        let float = |i: usize, name: &str| {
            cells[i]
                .parse::<f64>()
                .map_err(|e| format!("`{name}` = {:?}: {e}", cells[i]))
        };
        Ok(Self {
            stage: int(0, "stage")?,
            task: int(1, "task")?,
            step: int(2, "step")?,
            total: float(3, "total")?,
            sm: float(4, "sm")?,
            bal: float(5, "bal")?,
            recon_lang: float(6, "recon_lang")?,
            recon_obs: float(7, "recon_obs")?,
            kl: float(8, "kl")?,
            components: match cells[9] {
                "" => None,
                _ => Some(int(9, "components")?),
            },
        })
    }

    /// Whether the row comes before `(stage, step)` in the run.
    fn before(&self, (stage, step): (usize, usize)) -> bool {
        (self.stage, self.step) < (stage, step)
    }
}

fn io<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> Error + 'a {
    move |source| Error::Io {
        action,
        path: path.to_path_buf(),
        source,
    }
}

/// Reads a loss log. A last line without its newline (the run was killed while writing it)
/// is left out; any other bad line is an error naming the file, the line and the field.
pub fn read_losses(path: &Path) -> Result<Vec<LossRow>> {
    let text = std::fs::read_to_string(path).map_err(io("reading", path))?;
    let origin = path.display().to_string();
    let complete = text.rfind('\n').map_or("", |end| &text[..end]);
    let mut lines = complete.lines().enumerate();
    match lines.next() {
        Some((_, header)) if header == LOSS_HEADER => {}
        Some((_, header)) => {
            return Err(Error::Losses {
                origin,
                message: format!("line 1: header {header:?}, expected {LOSS_HEADER:?}"),
            });
        }
        // Not even a complete header: nothing was logged.
        None => return Ok(Vec::new()),
    }
    lines
        .map(|(i, line)| {
            LossRow::parse(line).map_err(|message| Error::Losses {
                origin: origin.clone(),
                message: format!("line {}: {message}", i + 1),
            })
        })
        .collect()
}

/// A loss log open for appending. Every row is written through at once (no buffer), so that
/// a checkpoint written after a step always finds that step's row on disk.
#[derive(Debug)]
pub struct LossLog {
    path: PathBuf,
    file: File,
}

impl LossLog {
    /// Starts `path` afresh (a run from its first task).
    pub fn create(path: &Path) -> Result<Self> {
        let mut file = File::create(path).map_err(io("writing", path))?;
        writeln!(file, "{LOSS_HEADER}").map_err(io("writing", path))?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Reopens `path` for a run resuming at step `step` of stage `stage`: the rows before
    /// that point are kept, those after it (steps taken after the checkpoint, taken again
    /// now) are dropped. A missing file starts afresh; an unreadable one is an error.
    pub fn resume(path: &Path, at: (usize, usize)) -> Result<Self> {
        Self::continue_from(path, path, at)
    }

    /// Opens `path` for a run that goes on at step `step` of stage `stage` from another run
    /// whose log is `from` (`stellar continue`): `path` starts with `from`'s rows before that
    /// point. A missing `from` starts `path` afresh; an unreadable one is an error.
    pub fn continue_from(from: &Path, path: &Path, (stage, step): (usize, usize)) -> Result<Self> {
        if !from.exists() {
            return Self::create(path);
        }
        let kept: Vec<LossRow> = read_losses(from)?
            .into_iter()
            .filter(|r| r.before((stage, step)))
            .collect();
        // Written beside and renamed over, so a crash now leaves the old log whole.
        let fresh = path.with_extension("csv.partial");
        let mut log = Self::create(&fresh)?;
        log.append(&kept)?;
        std::fs::rename(&fresh, path).map_err(io("renaming", &fresh))?;
        log.path = path.to_path_buf();
        Ok(log)
    }

    /// Appends rows.
    pub fn append(&mut self, rows: &[LossRow]) -> Result<()> {
        if rows.is_empty() {
            return Ok(());
        }
        let text: String = rows.iter().map(LossRow::to_line).collect();
        self.file
            .write_all(text.as_bytes())
            .map_err(io("writing", &self.path))
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// The text a loss log holding `rows` has.
pub fn losses_csv(rows: &[LossRow]) -> String {
    let mut out = format!("{LOSS_HEADER}\n");
    for r in rows {
        out.push_str(&r.to_line());
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn row(stage: usize, step: usize, total: f64) -> LossRow {
        LossRow {
            stage,
            task: stage + 3,
            step,
            total,
            sm: total / 3.0,
            bal: 1.0,
            recon_lang: 0.0,
            recon_obs: 1e-300,
            kl: f64::MIN_POSITIVE,
            components: (stage > 0).then_some(stage * 2),
        }
    }

    #[test]
    fn rows_read_back_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("losses.csv");
        let rows: Vec<LossRow> = (0..2)
            .flat_map(|s| (0..5).map(move |i| row(s, i, 0.1 * (i + 1) as f64 / 7.0)))
            .collect();
        let mut log = LossLog::create(&path).unwrap();
        log.append(&rows[..3]).unwrap();
        log.append(&rows[3..]).unwrap();
        drop(log);
        let back = read_losses(&path).unwrap();
        assert_eq!(back, rows);
        for (a, b) in back.iter().zip(&rows) {
            assert_eq!(a.total.to_bits(), b.total.to_bits());
            assert_eq!(a.sm.to_bits(), b.sm.to_bits());
        }
        assert_eq!(std::fs::read_to_string(&path).unwrap(), losses_csv(&rows));
    }

    #[test]
    fn resume_keeps_the_rows_before_the_checkpoint_and_drops_a_torn_last_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("losses.csv");
        let rows: Vec<LossRow> = (0..2)
            .flat_map(|s| (0..4).map(move |i| row(s, i, (s * 4 + i) as f64)))
            .collect();
        let mut text = losses_csv(&rows);
        // Killed while writing a row.
        text.push_str("1,4,4,0.5,0.1");
        std::fs::write(&path, &text).unwrap();
        assert_eq!(read_losses(&path).unwrap(), rows);
        let mut log = LossLog::resume(&path, (1, 2)).unwrap();
        assert_eq!(read_losses(&path).unwrap(), rows[..6].to_vec());
        log.append(&[row(1, 2, 9.0)]).unwrap();
        let back = read_losses(&path).unwrap();
        assert_eq!(back.len(), 7);
        assert_eq!(back[6], row(1, 2, 9.0));
        assert!(!dir.path().join("losses.csv.partial").exists());
        // Resuming at the run's start keeps nothing; a missing file starts afresh.
        LossLog::resume(&path, (0, 0)).unwrap();
        assert!(read_losses(&path).unwrap().is_empty());
        let other = dir.path().join("other.csv");
        LossLog::resume(&other, (3, 0)).unwrap();
        assert_eq!(
            std::fs::read_to_string(&other).unwrap(),
            format!("{LOSS_HEADER}\n")
        );
    }

    #[test]
    fn a_continued_run_starts_with_the_earlier_runs_rows() {
        let dir = tempfile::tempdir().unwrap();
        let (earlier, later) = (dir.path().join("a.csv"), dir.path().join("b.csv"));
        let rows: Vec<LossRow> = (0..3)
            .flat_map(|s| (0..2).map(move |i| row(s, i, 1.0 + i as f64)))
            .collect();
        std::fs::write(&earlier, losses_csv(&rows)).unwrap();
        let mut log = LossLog::continue_from(&earlier, &later, (2, 0)).unwrap();
        log.append(&[row(2, 0, 5.0)]).unwrap();
        let mut expected = rows[..4].to_vec();
        expected.push(row(2, 0, 5.0));
        assert_eq!(read_losses(&later).unwrap(), expected);
        // The earlier run's log is left as it was.
        assert_eq!(read_losses(&earlier).unwrap(), rows);
    }

    #[test]
    fn a_bad_line_is_an_error_naming_the_file_line_and_field() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("losses.csv");
        let mut text = losses_csv(&[row(0, 0, 1.0)]);
        text.push_str("0,3,1,abc,0,0,0,0,0,\n");
        std::fs::write(&path, &text).unwrap();
        let e = read_losses(&path).unwrap_err().to_string();
        assert!(
            e.contains("losses.csv") && e.contains("line 3") && e.contains("`total`"),
            "{e}"
        );
        // Resuming over it fails the same way and leaves the file as it was.
        assert!(LossLog::resume(&path, (0, 1)).is_err());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
        std::fs::write(&path, "stage,step\n").unwrap();
        let e = read_losses(&path).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("header"), "{e}");
    }
}
