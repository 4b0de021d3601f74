//! Decoding arrow columns into plain vectors, with errors naming file, field and row.

use std::path::Path;

use arrow::array::{Array, ArrayRef, AsArray, RecordBatch};
use arrow::datatypes::{DataType, Float32Type, Int64Type};
use stellar_data::Image;

use crate::error::{Error, Result};
use crate::keys;
use crate::png_codec::decode_png;

/// The column `name` of `batch`, or a field error naming the file.
pub(crate) fn column<'a>(batch: &'a RecordBatch, path: &Path, name: &str) -> Result<&'a ArrayRef> {
    batch
        .column_by_name(name)
        .ok_or_else(|| Error::field(path, name, "column missing from the data file"))
}

fn cast(arr: &ArrayRef, to: &DataType, path: &Path, field: &str) -> Result<ArrayRef> {
    if arr.data_type() == to {
        return Ok(arr.clone());
    }
    arrow::compute::cast(arr, to).map_err(|e| {
        Error::field(
            path,
            field,
            format!("cannot read {} as {to}: {e}", arr.data_type()),
        )
    })
}

fn no_nulls(arr: &dyn Array, path: &Path, field: &str, row0: usize) -> Result<()> {
    if arr.null_count() > 0 {
        let row = (0..arr.len()).find(|&i| arr.is_null(i)).unwrap_or(0);
        return Err(Error::field(
            path,
            field,
            format!("null value at row {}", row0 + row),
        ));
    }
    Ok(())
}

/// Reads an int64-compatible scalar column. `row0` is the file row of the batch's first row.
pub(crate) fn i64_column(
    arr: &ArrayRef,
    path: &Path,
    field: &str,
    row0: usize,
) -> Result<Vec<i64>> {
    let a = cast(arr, &DataType::Int64, path, field)?;
    no_nulls(a.as_ref(), path, field, row0)?;
    Ok(a.as_primitive::<Int64Type>().values().to_vec())
}

/// Reads a float32-compatible scalar column (finite values required).
pub(crate) fn f32_column(
    arr: &ArrayRef,
    path: &Path,
    field: &str,
    row0: usize,
) -> Result<Vec<f32>> {
    let a = cast(arr, &DataType::Float32, path, field)?;
    no_nulls(a.as_ref(), path, field, row0)?;
    let v = a.as_primitive::<Float32Type>().values().to_vec();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::field(
            path,
            field,
            format!("non-finite value {} at row {}", v[i], row0 + i),
        ));
    }
    Ok(v)
}

/// Reads a float64-compatible scalar column (finite values required).
pub(crate) fn f64_column(
    arr: &ArrayRef,
    path: &Path,
    field: &str,
    row0: usize,
) -> Result<Vec<f64>> {
    let a = cast(arr, &DataType::Float64, path, field)?;
    no_nulls(a.as_ref(), path, field, row0)?;
    let v = a
        .as_primitive::<arrow::datatypes::Float64Type>()
        .values()
        .to_vec();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::field(
            path,
            field,
            format!("non-finite value {} at row {}", v[i], row0 + i),
        ));
    }
    Ok(v)
}

/// Reads a vector column (fixed-size list or list of numbers) as rows of exactly `width`
/// finite f32 values.
pub(crate) fn f32_rows(
    arr: &ArrayRef,
    path: &Path,
    field: &str,
    width: usize,
    row0: usize,
) -> Result<Vec<Vec<f32>>> {
    no_nulls(arr.as_ref(), path, field, row0)?;
    // (values, offsets per row) for the three list layouts LeRobot files use.
    let (values, bounds): (ArrayRef, Vec<(usize, usize)>) = match arr.data_type() {
        DataType::FixedSizeList(_, n) => {
            let l = arr.as_fixed_size_list();
            let n = *n as usize;
            let b = (0..l.len())
                .map(|i| {
                    let o = l.value_offset(i) as usize;
                    (o, o + n)
                })
                .collect();
            (l.values().clone(), b)
        }
        DataType::List(_) => {
            let l = arr.as_list::<i32>();
            let o = l.value_offsets();
            let b = o
                .windows(2)
                .map(|w| (w[0] as usize, w[1] as usize))
                .collect();
            (l.values().clone(), b)
        }
        DataType::LargeList(_) => {
            let l = arr.as_list::<i64>();
            let o = l.value_offsets();
            let b = o
                .windows(2)
                .map(|w| (w[0] as usize, w[1] as usize))
                .collect();
            (l.values().clone(), b)
        }
        other => {
            return Err(Error::field(
                path,
                field,
                format!("expected a list of numbers, found {other}"),
            ));
        }
    };
    let values = cast(&values, &DataType::Float32, path, field)?;
    no_nulls(values.as_ref(), path, field, row0)?;
    let flat = values.as_primitive::<Float32Type>().values();
    let mut rows = Vec::with_capacity(bounds.len());
    for (i, (s, e)) in bounds.into_iter().enumerate() {
        if e - s != width {
            return Err(Error::field(
                path,
                field,
                format!(
                    "row {} has {} values, info.json declares shape [{width}]",
                    row0 + i,
                    e - s
                ),
            ));
        }
        let row = flat[s..e].to_vec();
        if let Some(j) = row.iter().position(|x| !x.is_finite()) {
            return Err(Error::field(
                path,
                field,
                format!(
                    "non-finite value {} at row {}, element {j}",
                    row[j],
                    row0 + i
                ),
            ));
        }
        rows.push(row);
    }
    Ok(rows)
}

/// The threads images are decoded on: one per core.
pub(crate) fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Fewest images worth a thread of their own.
const MIN_IMAGES_PER_THREAD: usize = 4;

/// `f` over every index of `0..n`, split into contiguous runs, one per core (the first on the
/// calling thread); the results in order, or the first error by index.
pub(crate) fn par_map<T: Send>(n: usize, f: impl Fn(usize) -> Result<T> + Sync) -> Result<Vec<T>> {
    let threads = cores().min(n / MIN_IMAGES_PER_THREAD).max(1);
    if threads == 1 {
        return (0..n).map(f).collect();
    }
    let bounds: Vec<usize> = (0..=threads).map(|i| i * n / threads).collect();
    let f = &f;
    let run = move |a: usize, b: usize| (a..b).map(f).collect::<Result<Vec<T>>>();
    let parts: Vec<Result<Vec<T>>> = std::thread::scope(|s| {
        let handles: Vec<_> = bounds[1..]
            .windows(2)
            .map(|w| {
                let (a, b) = (w[0], w[1]);
                s.spawn(move || run(a, b))
            })
            .collect();
        let mut parts = vec![run(bounds[0], bounds[1])];
        for h in handles {
            parts.push(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
        }
        parts
    });
    let mut out = Vec::with_capacity(n);
    for p in parts {
        out.extend(p?);
    }
    Ok(out)
}

/// Reads an image column (struct of `bytes` and `path`, as Hugging Face `datasets.Image`
/// stores it) and decodes each PNG to `shape` = `[h, w, c]`, on every core. Path-only entries
/// are read relative to the dataset root.
pub(crate) fn image_column(
    arr: &ArrayRef,
    path: &Path,
    field: &str,
    shape: &[usize],
    root: &Path,
    row0: usize,
) -> Result<Vec<Image>> {
    let Some(s) = arr.as_struct_opt() else {
        return Err(Error::field(
            path,
            field,
            format!(
                "expected an image struct {{bytes, path}}, found {}",
                arr.data_type()
            ),
        ));
    };
    no_nulls(arr.as_ref(), path, field, row0)?;
    let bytes = s.column_by_name(keys::IMAGE_BYTES);
    let small = bytes.and_then(|b| b.as_binary_opt::<i32>());
    let large = bytes.and_then(|b| b.as_binary_opt::<i64>());
    let paths = s
        .column_by_name(keys::IMAGE_PATH)
        .and_then(|p| p.as_string_opt::<i32>());
    let want_c = shape.get(2).copied().unwrap_or(3);
    par_map(s.len(), |i| {
        // The bytes stay in the Arrow buffer; only path-only entries are read into memory.
        let in_column: Option<&[u8]> = match (bytes, small, large) {
            (Some(b), ..) if b.is_null(i) => None,
            (_, Some(b), _) => Some(b.value(i)),
            (_, _, Some(b)) => Some(b.value(i)),
            _ => None,
        };
        let from_file;
        let encoded = match in_column {
            Some(b) => b,
            None => {
                let p = paths
                    .filter(|p| !p.is_null(i))
                    .map(|p| p.value(i))
                    .ok_or_else(|| {
                        Error::field(
                            path,
                            field,
                            format!("row {}: image has neither bytes nor path", row0 + i),
                        )
                    })?;
                let full = root.join(p);
                from_file = std::fs::read(&full).map_err(|source| Error::Io {
                    action: "reading image file",
                    path: full,
                    source,
                })?;
                from_file.as_slice()
            }
        };
        let img = decode_png(encoded, want_c)
            .map_err(|m| Error::field(path, field, format!("row {}: {m}", row0 + i)))?;
        if shape.len() == 3 && img.shape() != [shape[0], shape[1], shape[2]] {
            return Err(Error::field(
                path,
                field,
                format!(
                    "row {}: image is {:?}, info.json declares {shape:?}",
                    row0 + i,
                    img.shape()
                ),
            ));
        }
        Ok(img)
    })
}
