//! The pictures are real PNGs of the right size whose pixels follow the matrix.

#![allow(clippy::unwrap_used)]

use stellar_report::{SuccessMatrix, plot_success_curves, plot_success_heatmap};

fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h)
}

/// The RGB pixels of a PNG (decoded by the png crate).
fn image_pixels(bytes: &[u8]) -> Vec<[u8; 3]> {
    let mut dec = png::Decoder::new(std::io::Cursor::new(bytes));
    dec.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0u8; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf[..info.buffer_size()]
        .chunks(3)
        .map(|p| [p[0], p[1], p[2]])
        .collect()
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

#[test]
fn metric_bars_compare_methods_and_skip_undefined_metrics() {
    use stellar_report::{ClMetrics, MetricSummary, plot_metric_bars};
    let summary = |runs: &[ClMetrics]| MetricSummary::over_seeds(runs).unwrap();
    let er = summary(&[
        ClMetrics::from_matrix(
            &SuccessMatrix::from_rows(&[vec![0.8, 0.0], vec![0.2, 0.6]]).unwrap(),
        ),
        ClMetrics::from_matrix(
            &SuccessMatrix::from_rows(&[vec![0.6, 0.0], vec![0.4, 0.6]]).unwrap(),
        ),
    ]);
    let joint = SuccessMatrix::joint(vec!["a".into(), "b".into()], vec![0.7, 0.5], "t").unwrap();
    let multitask = summary(&[ClMetrics::from_matrix(&joint)]);
    assert!(multitask.mean.fwt.is_nan(), "the bound has no FWT");
    let rows = vec![("ER".to_string(), er), ("Multitask".to_string(), multitask)];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("metrics.png");
    plot_metric_bars(&rows, "CW10", &path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(png_size(&bytes), (560, 440));
    // Other numbers, another picture; three methods, a wider one.
    let mut other = rows.clone();
    other[0].1.mean.final_sr = 0.1;
    let path2 = dir.path().join("metrics2.png");
    plot_metric_bars(&other, "CW10", &path2).unwrap();
    assert_ne!(std::fs::read(&path2).unwrap(), bytes);
    other.push(("T-Stellar".into(), rows[0].1));
    let path3 = dir.path().join("metrics3.png");
    plot_metric_bars(&other, "CW10", &path3).unwrap();
    assert_eq!(
        png_size(&std::fs::read(&path3).unwrap()),
        (160 + 150 * 3, 440)
    );
    // Nothing to draw is an error naming the file.
    let e = plot_metric_bars(&[], "x", &dir.path().join("none.png")).unwrap_err();
    assert!(e.to_string().contains("none.png"), "{e}");
}

#[test]
fn loss_curves_draw_every_task_and_refuse_nothing_to_draw() {
    use stellar_report::{LossRow, plot_losses};
    let row = |stage: usize, step: usize| LossRow {
        stage,
        task: stage,
        step,
        total: 2.0 / (1.0 + step as f64) + 0.05,
        sm: 1.0 / (1.0 + step as f64) + 0.01,
        bal: 1.0,
        recon_lang: 0.1,
        recon_obs: 0.1,
        kl: 0.0,
        components: None,
    };
    let rows: Vec<LossRow> = (0..3)
        .flat_map(|s| (0..100).map(move |i| row(s, i)))
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("losses.png");
    plot_losses(&rows, 100, "ER s0: training loss", &path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(png_size(&bytes), (900, 420));
    // The image is not blank: the curves' blue and red are there.
    let img = image_pixels(&bytes);
    assert!(img.iter().any(|p| p[2] > 150 && p[0] < 80), "no blue curve");
    assert!(img.iter().any(|p| p[0] > 200 && p[1] < 100), "no red curve");
    let nan = vec![LossRow {
        total: f64::NAN,
        ..row(0, 0)
    }];
    let e = plot_losses(&nan, 100, "x", &dir.path().join("nan.png")).unwrap_err();
    assert!(
        e.to_string().contains("nan.png") && e.to_string().contains("no finite"),
        "{e}"
    );
}
