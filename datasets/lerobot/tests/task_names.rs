//! Task names in the task table (`meta/tasks.parquet`'s `stellar/name` column): written and
//! read back, tasks told apart by name (two scenes with one instruction stay two tasks, each
//! episode keeps its own), appends that meet a table written before names were kept, and a
//! name column of the wrong type refused naming the file and the field.

mod common;

use std::path::Path;
use std::sync::Arc;

use anyhow::Result;
use arrow::array::{ArrayRef, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema};
use common::*;
use stellar_data::{Episode, Task};
use stellar_lerobot::{LeRobotDataset, LeRobotWriter, keys};

const STOVE: &str = "turn on the stove";
const SCENE3: &str = "libero_90/KITCHEN_SCENE3_turn_on_the_stove";
const SCENE9: &str = "libero_90/KITCHEN_SCENE9_turn_on_the_stove";

fn named(seed: usize, instruction: &str, name: Option<&str>, len: usize) -> Result<Episode> {
    let mut e = episode(seed, instruction, len)?;
    e.task = Task {
        index: 0,
        instruction: instruction.into(),
        name: name.map(str::to_string),
    };
    Ok(e)
}

fn write(root: &Path, eps: &[Episode]) -> Result<()> {
    let mut w = LeRobotWriter::create(root, config())?;
    for e in eps {
        w.add_episode(e)?;
    }
    w.finish()?;
    Ok(())
}

fn append(root: &Path, eps: &[Episode]) -> Result<()> {
    let mut w = LeRobotWriter::append(root, config())?;
    for e in eps {
        w.add_episode(e)?;
    }
    w.finish()?;
    Ok(())
}

fn table(ds: &LeRobotDataset) -> Vec<(usize, String, Option<String>)> {
    ds.spec()
        .tasks
        .iter()
        .map(|t| (t.index, t.instruction.clone(), t.name.clone()))
        .collect()
}

#[test]
fn names_round_trip_and_two_scenes_of_one_instruction_stay_two_tasks() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("ds");
    let eps = vec![
        named(0, STOVE, Some(SCENE3), 4)?,
        named(1, STOVE, Some(SCENE9), 5)?,
        named(2, STOVE, Some(SCENE3), 3)?,
        named(3, HAMMER, None, 4)?,
        named(4, STOVE, Some(SCENE9), 6)?,
    ];
    write(&root, &eps)?;
    let ds = LeRobotDataset::open(&root)?;
    assert_eq!(
        table(&ds),
        vec![
            (0, STOVE.into(), Some(SCENE3.into())),
            (1, STOVE.into(), Some(SCENE9.into())),
            (2, HAMMER.into(), None),
        ]
    );
    // Each episode's task, from its frames where the text is shared, from the text otherwise.
    let by_episode: Vec<Option<usize>> = ds.episodes().iter().map(|e| e.task_index).collect();
    assert_eq!(
        by_episode,
        vec![Some(0), Some(1), Some(0), Some(2), Some(1)]
    );
    let tasks = ds.spec().tasks.clone();
    assert_eq!(ds.episodes_of(&tasks[0]), vec![0, 2]);
    assert_eq!(ds.episodes_of(&tasks[1]), vec![1, 4]);
    assert_eq!(ds.episodes_of(&tasks[2]), vec![3]);
    for (p, e) in eps.iter().enumerate() {
        let back = ds.read_episode(p)?;
        assert_eq!(back.task.name, e.task.name, "episode {p}");
        assert_eq!(back.task.instruction, e.task.instruction, "episode {p}");
        assert_eq!(back.frames, e.frames, "episode {p}");
    }
    Ok(())
}

#[test]
fn a_table_without_names_is_written_as_before() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("ds");
    write(&root, &first_batch()?)?;
    let file = std::fs::File::open(root.join(keys::TASKS_PARQUET))?;
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)?;
    let columns: Vec<String> = reader
        .schema()
        .fields()
        .iter()
        .map(|f| f.name().clone())
        .collect();
    assert_eq!(columns, vec![keys::TASK_INDEX, keys::TASK_PANDAS_INDEX]);
    let ds = LeRobotDataset::open(&root)?;
    assert!(ds.spec().tasks.iter().all(|t| t.name.is_none()));
    Ok(())
}

#[test]
fn appends_meet_tables_written_with_and_without_names() -> Result<()> {
    let dir = tempfile::tempdir()?;
    // Written before names were kept; a named episode of the same text joins its task.
    let old = dir.path().join("old");
    write(&old, &[named(0, HAMMER, None, 4)?])?;
    append(
        &old,
        &[
            named(1, HAMMER, Some("hammer-v3"), 3)?,
            named(2, PUSH, Some("push-v3"), 3)?,
        ],
    )?;
    let ds = LeRobotDataset::open(&old)?;
    assert_eq!(
        table(&ds),
        vec![
            (0, HAMMER.into(), None),
            (1, PUSH.into(), Some("push-v3".into())),
        ]
    );
    assert_eq!(ds.episodes_of(&ds.spec().tasks[0]), vec![0, 1]);

    // Written with names; an upload that knows only the instruction joins the named task.
    let new = dir.path().join("new");
    write(&new, &[named(0, HAMMER, Some("hammer-v3"), 4)?])?;
    append(&new, &[named(1, HAMMER, None, 3)?])?;
    let ds = LeRobotDataset::open(&new)?;
    assert_eq!(
        table(&ds),
        vec![(0, HAMMER.into(), Some("hammer-v3".into()))]
    );
    assert_eq!(ds.read_episode(1)?.task.name.as_deref(), Some("hammer-v3"));
    Ok(())
}

#[test]
fn a_name_column_that_is_not_text_is_refused_naming_the_file_and_the_field() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("ds");
    write(&root, &[named(0, HAMMER, Some("hammer-v3"), 4)?])?;
    let path = root.join(keys::TASKS_PARQUET);
    let schema = Arc::new(Schema::new(vec![
        Field::new(keys::TASK_INDEX, DataType::Int64, true),
        Field::new(keys::TASK_STELLAR_NAME, DataType::Binary, true),
        Field::new(keys::TASK_PANDAS_INDEX, DataType::Utf8, true),
    ]));
    let columns: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from(vec![0])),
        Arc::new(arrow::array::BinaryArray::from(vec![&[0xffu8, 0xfe][..]])),
        Arc::new(StringArray::from(vec![HAMMER])),
    ];
    let batch = RecordBatch::try_new(schema.clone(), columns)?;
    let mut w = parquet::arrow::ArrowWriter::try_new(std::fs::File::create(&path)?, schema, None)?;
    w.write(&batch)?;
    w.close()?;
    let err = LeRobotDataset::open(&root).unwrap_err().to_string();
    assert!(
        err.contains(&path.display().to_string()) && err.contains(keys::TASK_STELLAR_NAME),
        "{err}"
    );
    Ok(())
}
