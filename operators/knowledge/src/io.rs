//! Readers for latents: CSV (optional header) and NumPy `.npy`, with an optional group column
//! (the HDP's documents: tasks or episodes).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use ndarray::Array2;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// File format of latents.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LatentFormat {
    /// Comma-separated values, one latent per line, optional header line.
    Csv,
    /// NumPy `.npy`, a 2-D array of f64/f32/i64/i32 (C or Fortran order).
    Npy,
}

impl LatentFormat {
    /// Format from the file extension (`.csv`, `.npy`).
    pub fn from_path(path: &Path) -> Result<Self> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("csv") => Ok(Self::Csv),
            Some("npy") => Ok(Self::Npy),
            _ => Err(file_err(
                path,
                "cannot infer the format from the extension (expected .csv or .npy)",
            )),
        }
    }
}

/// Latents read from a file.
#[derive(Clone, Debug, PartialEq)]
pub struct Latents {
    /// N x D latents.
    pub x: Array2<f64>,
    /// Group id of every latent (0-based, in order of first appearance), when asked for.
    pub groups: Option<Vec<usize>>,
    /// Original label of every group id.
    pub group_labels: Vec<String>,
    /// Column names of `x` (from a CSV header, else `z0..`).
    pub columns: Vec<String>,
}

fn file_err(path: &Path, reason: impl Into<String>) -> Error {
    Error::File {
        reason: reason.into(),
        path: path.to_path_buf(),
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        source,
        path: PathBuf::from(path),
    }
}

/// Reads latents; `group_column` is a CSV header name or a 0-based column index.
pub fn read_latents(
    path: &Path,
    format: Option<LatentFormat>,
    group_column: Option<&str>,
) -> Result<Latents> {
    let format = match format {
        Some(f) => f,
        None => LatentFormat::from_path(path)?,
    };
    let (names, table) = match format {
        LatentFormat::Csv => read_csv_table(path)?,
        LatentFormat::Npy => {
            let m = read_npy(path)?;
            let names = (0..m.ncols()).map(|j| format!("z{j}")).collect();
            let table = m
                .outer_iter()
                .map(|r| r.iter().map(|v| Cell::Num(*v)).collect())
                .collect();
            (names, table)
        }
    };
    let ncols = names.len();
    let gcol = match group_column {
        None => None,
        Some(g) => Some(match names.iter().position(|n| n == g) {
            Some(i) => i,
            None => g
                .parse::<usize>()
                .ok()
                .filter(|&i| i < ncols)
                .ok_or_else(|| {
                    file_err(
                        path,
                        format!(
                            "group column `{g}` is neither a column name nor an index < {ncols}"
                        ),
                    )
                })?,
        }),
    };
    let d = ncols - usize::from(gcol.is_some());
    if d == 0 {
        return Err(file_err(path, "no latent columns"));
    }
    if table.is_empty() {
        return Err(file_err(path, "no rows (empty batch)"));
    }
    let mut x = Array2::zeros((table.len(), d));
    let mut groups = Vec::new();
    let mut ids: HashMap<String, usize> = HashMap::new();
    let mut labels = Vec::new();
    for (i, row) in table.iter().enumerate() {
        let mut c = 0;
        for (j, cell) in row.iter().enumerate() {
            if Some(j) == gcol {
                let key = match cell {
                    Cell::Num(v) => format!("{v}"),
                    Cell::Text(t) => t.clone(),
                };
                let next = ids.len();
                let id = *ids.entry(key.clone()).or_insert_with(|| {
                    labels.push(key);
                    next
                });
                groups.push(id);
                continue;
            }
            let v = match cell {
                Cell::Num(v) => *v,
                Cell::Text(t) => {
                    return Err(file_err(
                        path,
                        format!("row {i}, column `{}`: `{t}` is not a number", names[j]),
                    ));
                }
            };
            if !v.is_finite() {
                return Err(file_err(
                    path,
                    format!("row {i}, column `{}`: non-finite value {v}", names[j]),
                ));
            }
            x[[i, c]] = v;
            c += 1;
        }
    }
    let columns = names
        .iter()
        .enumerate()
        .filter(|(j, _)| Some(*j) != gcol)
        .map(|(_, n)| n.clone())
        .collect();
    Ok(Latents {
        x,
        groups: gcol.map(|_| groups),
        group_labels: labels,
        columns,
    })
}

/// Reads a plain numeric matrix (CSV or .npy by extension), e.g. initial responsibilities.
pub fn read_matrix(path: &Path) -> Result<Array2<f64>> {
    Ok(read_latents(path, None, None)?.x)
}

enum Cell {
    Num(f64),
    Text(String),
}

fn read_csv_table(path: &Path) -> Result<(Vec<String>, Vec<Vec<Cell>>)> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((_, first)) = lines.next() else {
        return Err(file_err(path, "empty file (empty batch)"));
    };
    let first_fields: Vec<&str> = first.split(',').map(str::trim).collect();
    let header = first_fields.iter().any(|f| f.parse::<f64>().is_err());
    let names: Vec<String> = if header {
        first_fields.iter().map(|s| s.to_string()).collect()
    } else {
        (0..first_fields.len()).map(|j| format!("z{j}")).collect()
    };
    let mut rows = Vec::new();
    let parse = |lineno: usize, line: &str| -> Result<Vec<Cell>> {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != names.len() {
            return Err(file_err(
                path,
                format!(
                    "line {}: {} fields but the first line has {} (wrong dimension)",
                    lineno + 1,
                    f.len(),
                    names.len()
                ),
            ));
        }
        Ok(f.iter()
            .map(|s| {
                s.parse::<f64>()
                    .map_or_else(|_| Cell::Text(s.to_string()), Cell::Num)
            })
            .collect())
    };
    if !header {
        rows.push(parse(0, first)?);
    }
    for (i, l) in lines {
        rows.push(parse(i, l)?);
    }
    Ok((names, rows))
}

/// Reads a 1-D or 2-D `.npy` array of little-endian f64, f32, i64 or i32 as f64.
pub fn read_npy(path: &Path) -> Result<Array2<f64>> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(file_err(path, "not a .npy file (bad magic)"));
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(file_err(path, format!("unsupported .npy version {v}"))),
    };
    let header = bytes
        .get(start..start + hlen)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| file_err(path, "truncated .npy header"))?;
    let field = |key: &str| -> Option<&str> {
        let i = header.find(&format!("'{key}'"))?;
        let rest = header[i + key.len() + 2..]
            .trim_start()
            .strip_prefix(':')?
            .trim_start();
        Some(rest)
    };
    let descr = field("descr")
        .and_then(|r| r.strip_prefix('\''))
        .and_then(|r| r.split('\'').next())
        .ok_or_else(|| file_err(path, "no descr in .npy header"))?;
    let fortran = field("fortran_order").is_some_and(|r| r.starts_with("True"));
    let shape_txt = field("shape")
        .and_then(|r| r.strip_prefix('('))
        .and_then(|r| r.split(')').next())
        .ok_or_else(|| file_err(path, "no shape in .npy header"))?;
    let shape: Vec<usize> = shape_txt
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| file_err(path, format!("bad shape entry `{s}`")))
        })
        .collect::<Result<_>>()?;
    let (n, d) = match shape.as_slice() {
        [n] => (*n, 1),
        [n, d] => (*n, *d),
        _ => {
            return Err(file_err(
                path,
                format!("expected a 1-D or 2-D array, shape is {shape:?}"),
            ));
        }
    };
    let width = match descr {
        "<f8" | "<i8" => 8,
        "<f4" | "<i4" => 4,
        other => {
            return Err(file_err(
                path,
                format!("unsupported dtype `{other}` (need <f8, <f4, <i8 or <i4)"),
            ));
        }
    };
    let data = &bytes[start + hlen..];
    if data.len() < n * d * width {
        return Err(file_err(
            path,
            format!("truncated data: {} bytes for shape ({n}, {d})", data.len()),
        ));
    }
    let val = |i: usize| -> f64 {
        let b = &data[i * width..(i + 1) * width];
        match descr {
            "<f8" => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
            "<i8" => i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f64,
            "<f4" => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            _ => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        }
    };
    let mut x = Array2::zeros((n, d));
    for i in 0..n {
        for j in 0..d {
            x[[i, j]] = val(if fortran { j * n + i } else { i * d + j });
        }
    }
    Ok(x)
}

/// Writes a 2-D f64 array as `.npy` (version 1, C order); used by tests and tools.
pub fn write_npy(path: &Path, x: &Array2<f64>) -> Result<()> {
    let mut header = format!(
        "{{'descr': '<f8', 'fortran_order': False, 'shape': ({}, {}), }}",
        x.nrows(),
        x.ncols()
    );
    while !(10 + header.len() + 1).is_multiple_of(64) {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + 8 * x.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in x.iter() {
        out.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(path, out).map_err(io_err(path))
}
