//! `stellar close`: the closing record of an open task stream (`stellar run --follow`).

use std::path::PathBuf;

use crate::feed::StreamRecord;

/// Arguments of `stellar close`.
#[derive(Debug, clap::Args)]
pub struct CloseArgs {
    /// The dataset a `stellar run --follow` is following.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Tasks that are complete (names or instructions), comma separated.
    #[arg(long, value_delimiter = ',')]
    pub task: Vec<String>,
    /// No task will follow the ones in the dataset: the run ends after learning them.
    #[arg(long)]
    pub end: bool,
}

/// Runs `stellar close`: adds the tasks to `meta/stellar_stream.json` (replaced atomically).
pub fn run(args: &CloseArgs) -> anyhow::Result<()> {
    let ds = stellar_lerobot::LeRobotDataset::open(&args.dataset)?;
    let all = &ds.spec().tasks;
    let mut record = StreamRecord::load(&args.dataset)?;
    for task in crate::run::select_tasks(all, &args.task, &args.dataset)? {
        if args.task.is_empty() {
            break;
        }
        if !record.closed.contains(&task.instruction) {
            record.closed.push(task.instruction);
        }
    }
    record.ended |= args.end;
    record.save(&args.dataset)?;
    println!(
        "{}: {} task(s) closed{}",
        args.dataset.display(),
        record.closed.len(),
        if record.ended { ", stream ended" } else { "" }
    );
    Ok(())
}
