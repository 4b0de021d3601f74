//! The pictures are real PNGs of the right size whose pixels follow the matrix.

#![allow(clippy::unwrap_used)]

use stellar_report::{SuccessMatrix, plot_success_curves, plot_success_heatmap};

fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h)
}

#[test]
fn heatmap_and_curves_are_pngs() {
    let r = SuccessMatrix::from_rows(&[
        vec![1.0, 0.0, 0.0],
        vec![0.5, 0.9, 0.0],
        vec![0.2, 0.7, 1.0],
    ])
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let heat = dir.path().join("R.png");
    plot_success_heatmap(&r, "success matrix", &heat).unwrap();
    let bytes = std::fs::read(&heat).unwrap();
    assert_eq!(png_size(&bytes), (330 + 60 * 3, 120 + 60 * 3));
    let curves = dir.path().join("curves.png");
    plot_success_curves(&r, "success curves", &curves).unwrap();
    assert_eq!(png_size(&std::fs::read(&curves).unwrap()), (720, 420));
    // A different matrix draws a different picture.
    let other = SuccessMatrix::from_rows(&[
        vec![0.0, 0.0, 0.0],
        vec![0.0, 0.1, 0.0],
        vec![0.0, 0.0, 0.2],
    ])
    .unwrap();
    let heat2 = dir.path().join("R2.png");
    plot_success_heatmap(&other, "success matrix", &heat2).unwrap();
    assert_ne!(std::fs::read(&heat2).unwrap(), bytes);
}

#[test]
fn unwritable_path_is_an_error_naming_it() {
    let r = SuccessMatrix::from_rows(&[vec![1.0]]).unwrap();
    let e =
        plot_success_heatmap(&r, "x", std::path::Path::new("/nonexistent/dir/R.png")).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/dir/R.png"), "{e}");
}
