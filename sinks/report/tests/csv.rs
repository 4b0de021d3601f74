//! Reading and writing success matrices, and the errors bad files give.

#![allow(clippy::unwrap_used)]

use stellar_report::{SuccessMatrix, parse_csv, read_csv, to_csv, write_csv};

#[test]
fn header_and_stage_column_round_trip() {
    let text = "stage,hammer-v3,push-wall-v3\n1,0.9,\n2,0.7,0.8\n";
    let r = parse_csv(text, "t").unwrap();
    assert_eq!(r.tasks(), ["hammer-v3", "push-wall-v3"]);
    assert_eq!(r.get(1, 0), Some(0.7));
    assert_eq!(r.get(0, 1), None);
    assert_eq!(to_csv(&r), text);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("R.csv");
    write_csv(&r, &path).unwrap();
    assert_eq!(read_csv(&path).unwrap(), r);
}

#[test]
fn bare_numbers_without_labels() {
    let r = parse_csv("0.5,0.1\n0.4,1\n", "t").unwrap();
    assert_eq!(r.tasks(), ["task_1", "task_2"]);
    assert_eq!(r.get(0, 1), Some(0.1));
}

#[test]
fn bare_numbers_whose_first_column_looks_like_stages() {
    // 1 and 1 in the first column are rates here: 2 cells per row for 2 rows means no labels.
    let r = parse_csv("1,0\n1,1\n", "t").unwrap();
    assert_eq!(r.tasks().len(), 2);
    assert_eq!(r.get(1, 0), Some(1.0));
}

fn err(text: &str) -> String {
    parse_csv(text, "R.csv").unwrap_err().to_string()
}

#[test]
fn errors_name_the_file_and_the_cell() {
    let e = err("stage,a,b\n1,0.9,\n2,1.5,0.8\n");
    assert!(
        e.contains("R.csv") && e.contains("row 2, column 1 (a)") && e.contains("[0, 1]"),
        "{e}"
    );
    let e = err("stage,a,b\n1,0.9,\n2,,0.8\n");
    assert!(
        e.contains("row 2, column 1 (a)") && e.contains("missing"),
        "{e}"
    );
    let e = err("stage,a,b\n1,0.9\n");
    assert!(e.contains("line 2") && e.contains("expected 3"), "{e}");
    let e = err("stage,a,b\n1,0.9,x\n");
    assert!(e.contains("'x' is not a number"), "{e}");
    let e = err("0.1\n0.2\n");
    assert!(e.contains("at most one row per task"), "{e}");
    assert!(err("").contains("empty"));
    assert!(err("0.5,nan\nnan,0.5\n").contains("missing"));
    let missing = read_csv(std::path::Path::new("/nonexistent/R.csv")).unwrap_err();
    assert!(missing.to_string().contains("/nonexistent/R.csv"));
}

#[test]
fn nan_values_are_rejected_in_memory_too() {
    assert!(SuccessMatrix::from_rows(&[vec![f64::NAN]]).is_err());
}
