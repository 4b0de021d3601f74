//! Bad input is an error naming the file and the field, never a panic.

mod common;
use common::{open_tabular, sample};

use std::path::Path;

use anyhow::Result;

fn copy_dir(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to)?;
    for e in std::fs::read_dir(from)? {
        let e = e?;
        let dst = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &dst)?;
        } else {
            std::fs::copy(e.path(), dst)?;
        }
    }
    Ok(())
}

fn sample_copy() -> Result<tempfile::TempDir> {
    let dir = tempfile::tempdir()?;
    copy_dir(&sample(), dir.path())?;
    Ok(dir)
}

#[test]
fn corrupt_data_parquet_names_the_file() -> Result<()> {
    let dir = sample_copy()?;
    let data = dir.path().join("data/chunk-000/file-000.parquet");
    let mut bytes = std::fs::read(&data)?;
    let mid = bytes.len() / 2;
    bytes.truncate(mid);
    std::fs::write(&data, bytes)?;
    let ds = open_tabular(dir.path())?;
    let err = ds
        .read_episode(0)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("data/chunk-000/file-000.parquet"), "{err}");
    assert!(err.contains("parquet"), "{err}");
    Ok(())
}

#[test]
fn missing_data_file_names_the_file() -> Result<()> {
    let dir = sample_copy()?;
    std::fs::remove_file(dir.path().join("data/chunk-000/file-000.parquet"))?;
    let ds = open_tabular(dir.path())?;
    let err = ds
        .read_episode(1)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        err.contains("opening parquet file") && err.contains("file-000.parquet"),
        "{err}"
    );
    Ok(())
}

#[test]
fn missing_info_names_the_file() {
    let dir = tempfile::tempdir().ok();
    let err = dir
        .as_ref()
        .map(|d| {
            open_tabular(d.path())
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default()
        })
        .unwrap_or_default();
    assert!(err.contains("meta/info.json"), "{err}");
}

#[test]
fn wrong_shape_in_info_names_the_field() -> Result<()> {
    let dir = sample_copy()?;
    let p = dir.path().join("meta/info.json");
    let text = std::fs::read_to_string(&p)?;
    let mut v: serde_json::Value = serde_json::from_str(&text)?;
    v["features"]["action"]["shape"] = serde_json::json!([7]);
    std::fs::write(&p, v.to_string())?;
    let ds = open_tabular(dir.path())?;
    let err = ds
        .read_episode(0)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        err.contains("field `action`") && err.contains("declares shape [7]"),
        "{err}"
    );
    assert!(err.contains("file-000.parquet"), "{err}");
    Ok(())
}

#[test]
fn unsupported_version_names_the_field() -> Result<()> {
    let dir = sample_copy()?;
    let p = dir.path().join("meta/info.json");
    let text = std::fs::read_to_string(&p)?.replace("\"v3.0\"", "\"v1.6\"");
    std::fs::write(&p, text)?;
    let err = open_tabular(dir.path())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        err.contains("codebase_version") && err.contains("v1.6"),
        "{err}"
    );
    Ok(())
}

#[test]
fn nan_action_in_parquet_names_file_field_and_row() -> Result<()> {
    use std::sync::Arc;

    use arrow::array::{Array, AsArray, FixedSizeListArray, Float32Array, RecordBatch};
    use parquet::arrow::ArrowWriter;
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

    let dir = sample_copy()?;
    let data = dir.path().join("data/chunk-000/file-000.parquet");
    let batches: Vec<RecordBatch> =
        ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&data)?)?
            .build()?
            .collect::<std::result::Result<_, _>>()?;
    let schema = batches[0].schema();
    let all = arrow::compute::concat_batches(&schema, &batches)?;
    let idx = schema.index_of("action")?;
    let action = all.column(idx).as_fixed_size_list();
    let mut values: Vec<f32> = action
        .values()
        .as_primitive::<arrow::datatypes::Float32Type>()
        .values()
        .to_vec();
    // Row 400 is frame 27 of episode 1; poison its third element.
    values[400 * 6 + 2] = f32::NAN;
    let field = match action.data_type() {
        arrow::datatypes::DataType::FixedSizeList(f, _) => f.clone(),
        other => anyhow::bail!("unexpected action type {other}"),
    };
    let poisoned =
        FixedSizeListArray::try_new(field, 6, Arc::new(Float32Array::from(values)), None)?;
    let mut cols = all.columns().to_vec();
    cols[idx] = Arc::new(poisoned);
    let out = RecordBatch::try_new(schema.clone(), cols)?;
    let mut w = ArrowWriter::try_new(std::fs::File::create(&data)?, schema, None)?;
    w.write(&out)?;
    w.close()?;
    let ds = open_tabular(dir.path())?;
    assert!(ds.read_episode(0).is_ok());
    let err = ds
        .read_episode(1)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        err.contains("field `action`") && err.contains("NaN") && err.contains("row 400"),
        "{err}"
    );
    assert!(err.contains("file-000.parquet"), "{err}");
    Ok(())
}
