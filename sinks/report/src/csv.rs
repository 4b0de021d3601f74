//! Success matrices as CSV: one row per learning stage, one column per task.
//!
//! ```text
//! stage,hammer-v3,push-wall-v3,faucet-close-v3
//! 1,0.9,,
//! 2,0.7,0.8,
//! 3,0.6,0.5,1.0
//! ```
//!
//! The header row and the leading stage-label column are optional (a first row or column that
//! does not parse as numbers is taken as labels). Empty cells, `nan` or `-` mark tasks not yet
//! evaluated, which is allowed only above the diagonal.
//!
//! A matrix of offline action errors (lower is better) starts with the comment line
//! `# measure: action_error`; without it the cells are success rates.
//!
//! A joint (multitask) matrix is one row labelled `all`, every cell present:
//!
//! ```text
//! stage,hammer-v3,push-wall-v3,faucet-close-v3
//! all,0.9,0.8,1.0
//! ```

use std::path::Path;

use crate::error::{Error, Result};
use crate::matrix::SuccessMatrix;
use crate::measure::Measure;

/// Parses a success matrix from CSV text. `origin` names the source in errors.
pub fn parse_csv(text: &str, origin: &str) -> Result<SuccessMatrix> {
    let fail = |message: String| Error::Matrix {
        origin: origin.to_string(),
        message,
    };
    let measure = match text
        .lines()
        .filter_map(|l| l.trim().strip_prefix('#'))
        .find_map(|c| c.trim().strip_prefix("measure:"))
    {
        None => Measure::SuccessRate,
        Some(slug) => Measure::from_slug(slug.trim())
            .ok_or_else(|| fail(format!("unknown measure `{}`", slug.trim())))?,
    };
    let mut lines: Vec<(usize, Vec<String>)> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|(n, l)| (n + 1, l.split(',').map(|c| c.trim().to_string()).collect()))
        .collect();
    if lines.is_empty() {
        return Err(fail("empty file: no rows".into()));
    }
    let header = if lines[0]
        .1
        .iter()
        .any(|c| !c.is_empty() && parse_cell(c).is_err())
    {
        Some(lines.remove(0).1)
    } else {
        None
    };
    if lines.is_empty() {
        return Err(fail("a header but no learning stages (rows)".into()));
    }
    // A stage-label column: the header's first cell names it ("stage"), or the first cells of
    // the data rows are integers 1..=M in order.
    let labelled = header
        .as_ref()
        .is_some_and(|h| h.first().is_some_and(|c| c.eq_ignore_ascii_case("stage")))
        || lines
            .iter()
            .enumerate()
            .all(|(i, (_, cells))| cells.first().is_some_and(|c| *c == (i + 1).to_string()))
            && lines.iter().all(|(_, cells)| cells.len() > lines.len());
    let skip = usize::from(labelled);
    let width = lines[0].1.len().saturating_sub(skip);
    let tasks: Vec<String> = match &header {
        Some(h) => h.iter().skip(skip).cloned().collect(),
        None => (1..=width).map(|j| format!("task_{j}")).collect(),
    };
    let mut rows = Vec::with_capacity(lines.len());
    for (line_no, cells) in &lines {
        if cells.len() != tasks.len() + skip {
            return Err(fail(format!(
                "line {line_no}: {} cells, expected {} ({} tasks{})",
                cells.len(),
                tasks.len() + skip,
                tasks.len(),
                if skip == 1 {
                    " plus the stage label"
                } else {
                    ""
                }
            )));
        }
        let mut row = Vec::with_capacity(tasks.len());
        for (j, cell) in cells.iter().skip(skip).enumerate() {
            let value = parse_cell(cell).map_err(|()| {
                fail(format!(
                    "line {line_no}, column {} ({}): '{cell}' is not a number",
                    j + 1,
                    tasks[j]
                ))
            })?;
            row.push(value);
        }
        rows.push(row);
    }
    let joint = skip == 1
        && lines.len() == 1
        && lines[0]
            .1
            .first()
            .is_some_and(|c| c.eq_ignore_ascii_case(JOINT_LABEL));
    if joint {
        let row = rows.remove(0);
        let row: Option<Vec<f64>> = row.into_iter().collect();
        let row = row.ok_or_else(|| {
            fail("the joint (`all`) row must evaluate every task: a cell is empty".into())
        })?;
        return SuccessMatrix::joint_with_measure(tasks, row, measure, origin);
    }
    SuccessMatrix::with_measure(tasks, rows, measure, origin)
}

/// Stage label of a joint (multitask) matrix's one row.
const JOINT_LABEL: &str = "all";

fn parse_cell(cell: &str) -> std::result::Result<Option<f64>, ()> {
    match cell {
        "" | "-" => Ok(None),
        c if c.eq_ignore_ascii_case("nan") => Ok(None),
        c => c.parse::<f64>().map(Some).map_err(|_| ()),
    }
}

/// Reads a success matrix from a CSV file.
pub fn read_csv(path: &Path) -> Result<SuccessMatrix> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        action: "reading",
        path: path.to_path_buf(),
        source,
    })?;
    parse_csv(&text, &path.display().to_string())
}

/// Renders a success matrix as CSV with a header and a stage column; unevaluated cells are empty;
/// a joint matrix's row is labelled `all`.
pub fn to_csv(r: &SuccessMatrix) -> String {
    let mut out = String::new();
    if r.measure() != Measure::SuccessRate {
        out.push_str(&format!("# measure: {}\n", r.measure().slug()));
    }
    out.push_str("stage");
    for t in r.tasks() {
        out.push(',');
        out.push_str(t);
    }
    out.push('\n');
    for (i, row) in r.rows().iter().enumerate() {
        if r.is_joint() {
            out.push_str(JOINT_LABEL);
        } else {
            out.push_str(&(i + 1).to_string());
        }
        for cell in row {
            out.push(',');
            if let Some(v) = cell {
                out.push_str(&v.to_string());
            }
        }
        out.push('\n');
    }
    out
}

/// Writes a success matrix as CSV (see [`to_csv`]).
pub fn write_csv(r: &SuccessMatrix, path: &Path) -> Result<()> {
    std::fs::write(path, to_csv(r)).map_err(|source| Error::Io {
        action: "writing",
        path: path.to_path_buf(),
        source,
    })
}
