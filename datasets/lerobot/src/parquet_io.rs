//! Opening parquet files with errors that name the file.

use std::fs::File;
use std::path::Path;

use arrow::array::RecordBatch;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};

use crate::error::{Error, Result};

/// Opens `path` for reading, mapping failures to errors that name it.
pub(crate) fn open_builder(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let file = File::open(path).map_err(|source| Error::Io {
        action: "opening parquet file",
        path: path.to_path_buf(),
        source,
    })?;
    ParquetRecordBatchReaderBuilder::try_new(file).map_err(|source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads the named top-level columns of a whole (small, metadata) parquet file; absent names
/// are skipped, so callers check for the columns they require.
pub(crate) fn read_columns(path: &Path, wanted: &dyn Fn(&str) -> bool) -> Result<Vec<RecordBatch>> {
    let builder = open_builder(path)?;
    let roots: Vec<usize> = builder
        .schema()
        .fields()
        .iter()
        .enumerate()
        .filter(|(_, f)| wanted(f.name()))
        .map(|(i, _)| i)
        .collect();
    let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
    let reader = builder
        .with_projection(mask)
        .build()
        .map_err(|source| Error::Parquet {
            path: path.to_path_buf(),
            source,
        })?;
    collect(reader, path)
}

/// Drains a record-batch reader.
pub(crate) fn collect(reader: ParquetRecordBatchReader, path: &Path) -> Result<Vec<RecordBatch>> {
    reader
        .map(|b| {
            b.map_err(|source| Error::Arrow {
                path: path.to_path_buf(),
                source,
            })
        })
        .collect()
}
