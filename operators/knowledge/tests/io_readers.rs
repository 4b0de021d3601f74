//! Readers: CSV with header and group column, .npy (f64 / f32, C and Fortran order), and errors
//! that name the file and the problem.

use ndarray::array;
use stellar_knowledge::io::{LatentFormat, read_latents, read_npy, write_npy};

#[test]
fn csv_with_header_and_groups() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("z.csv");
    std::fs::write(&p, "z0,task,z1\n1.5,pick,2\n-0.25,place,3e-1\n4,pick,5\n").expect("write");
    let l = read_latents(&p, None, Some("task")).expect("read");
    assert_eq!(l.x, array![[1.5, 2.0], [-0.25, 0.3], [4.0, 5.0]]);
    assert_eq!(l.groups, Some(vec![0, 1, 0]));
    assert_eq!(
        l.group_labels,
        vec!["pick".to_string(), "place".to_string()]
    );
    assert_eq!(l.columns, vec!["z0".to_string(), "z1".to_string()]);
    // Headerless, group by index.
    let q = dir.path().join("y.csv");
    std::fs::write(&q, "1,2,7\n3,4,7\n").expect("write");
    let l = read_latents(&q, None, Some("2")).expect("read");
    assert_eq!(l.x, array![[1.0, 2.0], [3.0, 4.0]]);
    assert_eq!(l.groups, Some(vec![0, 0]));
}

#[test]
fn npy_round_trip_and_other_dtypes() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("z.npy");
    let x = array![[1.0, -2.5, 3.25], [4.0, 5.0, 6.125]];
    write_npy(&p, &x).expect("write");
    assert_eq!(read_npy(&p).expect("read"), x);
    assert_eq!(LatentFormat::from_path(&p).expect("fmt"), LatentFormat::Npy);
    let l = read_latents(&p, None, Some("0")).expect("groups from column 0");
    assert_eq!(l.x, array![[-2.5, 3.25], [5.0, 6.125]]);
    // A hand-made Fortran-order f32 file.
    let mut header = "{'descr': '<f4', 'fortran_order': True, 'shape': (2, 2), }".to_string();
    while !(10 + header.len() + 1).is_multiple_of(64) {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in [1.0f32, 3.0, 2.0, 4.0] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let q = dir.path().join("f.npy");
    std::fs::write(&q, bytes).expect("write");
    assert_eq!(read_npy(&q).expect("read"), array![[1.0, 2.0], [3.0, 4.0]]);
}

#[test]
fn bad_files_are_clear_errors() {
    let dir = tempfile::tempdir().expect("tmp");
    let nan = dir.path().join("nan.csv");
    std::fs::write(&nan, "1,2\n3,NaN\n").expect("write");
    let e = read_latents(&nan, None, None).expect_err("nan").to_string();
    assert!(e.contains("non-finite") && e.contains("nan.csv"), "{e}");
    let ragged = dir.path().join("ragged.csv");
    std::fs::write(&ragged, "1,2\n3\n").expect("write");
    let e = read_latents(&ragged, None, None)
        .expect_err("ragged")
        .to_string();
    assert!(e.contains("wrong dimension") && e.contains("line 2"), "{e}");
    let empty = dir.path().join("empty.csv");
    std::fs::write(&empty, "a,b\n").expect("write");
    assert!(
        read_latents(&empty, None, None)
            .expect_err("empty")
            .to_string()
            .contains("empty batch")
    );
    let txt = dir.path().join("z.txt");
    std::fs::write(&txt, "1").expect("write");
    assert!(read_latents(&txt, None, None).is_err());
    let junk = dir.path().join("junk.npy");
    std::fs::write(&junk, b"not numpy at all").expect("write");
    assert!(
        read_npy(&junk)
            .expect_err("magic")
            .to_string()
            .contains("bad magic")
    );
    let g = dir.path().join("g.csv");
    std::fs::write(&g, "a,b\n1,2\n").expect("write");
    assert!(
        read_latents(&g, None, Some("task"))
            .expect_err("no col")
            .to_string()
            .contains("group column")
    );
}

#[test]
fn fit_report_round_trips_through_a_file() {
    use stellar_knowledge::{FitMode, FitReport, KnowledgeConfig, fit_latents};
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("z.csv");
    let mut text = String::from("a,b\n");
    for i in 0..60 {
        let c = if i < 30 { 0.0 } else { 5.0 };
        text.push_str(&format!(
            "{},{}\n",
            c + 0.01 * (i % 7) as f64,
            c - 0.02 * (i % 5) as f64
        ));
    }
    std::fs::write(&p, text).expect("write");
    let l = read_latents(&p, None, None).expect("read");
    let r = fit_latents(&KnowledgeConfig::default(), &l, FitMode::Memoized).expect("fit");
    assert_eq!(r.k, 2);
    assert_eq!(r.counts.len(), 2);
    assert!(!r.history.is_empty());
    let out = dir.path().join("m.json");
    std::fs::write(&out, r.to_json().expect("json")).expect("write");
    assert_eq!(FitReport::load(&out).expect("load"), r);
    // Full-batch mode from responsibilities, with the ELBO recorded per iteration.
    let init = ndarray::Array2::from_elem((60, 1), 1.0);
    let r = fit_latents(
        &KnowledgeConfig::default(),
        &l,
        FitMode::FullBatch {
            iters: 4,
            init_resp: init,
        },
    )
    .expect("vb");
    assert_eq!(r.history.len(), 4);
    let bad = ndarray::Array2::from_elem((59, 1), 1.0);
    assert!(
        fit_latents(
            &KnowledgeConfig::default(),
            &l,
            FitMode::FullBatch {
                iters: 4,
                init_resp: bad
            }
        )
        .is_err()
    );
}
