//! The `stellar` binary end to end: subcommands, their output and their errors.

#![allow(clippy::unwrap_used)]

use std::process::Command;

fn stellar(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_stellar"))
        .args(args)
        .output()
        .expect("run stellar");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn every_subcommand_has_help() {
    let (ok, top, _) = stellar(&["--help"]);
    assert!(ok);
    let subcommands: Vec<&str> = top
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|s| *s != "help")
        .collect();
    assert!(subcommands.contains(&"metrics"), "{top}");
    for sub in subcommands {
        let (ok, text, err) = stellar(&[sub, "--help"]);
        assert!(ok, "{sub} --help failed: {err}");
        assert!(text.contains("Usage:"), "{sub}: {text}");
    }
}

#[test]
fn metrics_of_two_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("seed0.csv");
    let b = dir.path().join("seed1.csv");
    // seed 0: FWT .9, NBT 1/6, AUC .8, Final SR .7 (see stellar-report's tests)
    std::fs::write(&a, "stage,t1,t2,t3\n1,0.8,,\n2,0.6,0.9,\n3,0.4,0.7,1.0\n").unwrap();
    // seed 1: no forgetting, all ones: FWT 1, NBT 0, AUC 1, Final SR 1
    std::fs::write(&b, "stage,t1,t2,t3\n1,1,,\n2,1,1,\n3,1,1,1\n").unwrap();
    let (ok, out, err) = stellar(&[
        "metrics",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--method",
        "T-Stellar",
        "--format",
        "csv",
    ]);
    assert!(ok, "{err}");
    let line = out.lines().nth(1).unwrap();
    let cells: Vec<&str> = line.split(',').collect();
    assert_eq!(cells[0], "T-Stellar");
    assert_eq!(cells[1], "2");
    let fwt: f64 = cells[2].parse().unwrap();
    let fwt_std: f64 = cells[3].parse().unwrap();
    let nbt: f64 = cells[4].parse().unwrap();
    let final_sr: f64 = cells[8].parse().unwrap();
    assert!((fwt - 0.95).abs() < 1e-12);
    assert!((fwt_std - (2.0f64 * 0.05 * 0.05).sqrt()).abs() < 1e-12);
    assert!((nbt - 1.0 / 12.0).abs() < 1e-12);
    assert!((final_sr - 0.85).abs() < 1e-12);

    let (ok, md, _) = stellar(&["metrics", a.to_str().unwrap(), "--show-matrix"]);
    assert!(ok);
    assert!(
        md.contains("| run | 1 | 90.0 | 16.7 | 80.0 | 70.0 |"),
        "{md}"
    );
    assert!(md.contains("| 1 | 80 | · | · |"), "{md}");
}

#[test]
fn metrics_by_variant_groups_run_files_and_draws_the_comparison() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name);
    // Two T-Stellar seeds as in `metrics_of_two_seeds`, one ER seed, a joint multitask bound.
    std::fs::write(
        p("R_t_stellar_seed0.csv"),
        "stage,t1,t2,t3\n1,0.8,,\n2,0.6,0.9,\n3,0.4,0.7,1.0\n",
    )
    .unwrap();
    std::fs::write(
        p("R_t_stellar_seed1.csv"),
        "stage,t1,t2,t3\n1,1,,\n2,1,1,\n3,1,1,1\n",
    )
    .unwrap();
    std::fs::write(
        p("R_er_seed0.csv"),
        "stage,t1,t2,t3\n1,1,,\n2,1,1,\n3,1,1,1\n",
    )
    .unwrap();
    let files = [
        "R_t_stellar_seed0.csv",
        "R_er_seed0.csv",
        "R_t_stellar_seed1.csv",
    ];
    let mut args: Vec<String> = vec!["metrics".into(), "--by-variant".into()];
    args.extend(files.iter().map(|f| p(f).display().to_string()));
    args.extend(["--plot".into(), p("plots").display().to_string()]);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let (ok, md, err) = stellar(&refs);
    assert!(ok, "{err}");
    // First appearance orders the rows; T-Stellar's two seeds are one row.
    let rows: Vec<&str> = md
        .lines()
        .filter(|l| l.starts_with("| T-Stellar") || l.starts_with("| ER"))
        .collect();
    assert_eq!(rows.len(), 2, "{md}");
    // Two seeds, FWT 90 and 100: the Student-t interval 95 ± t(0.975, 1) * 7.07 / sqrt(2).
    assert!(
        rows[0].starts_with("| T-Stellar | 2 | 95.0 [31.5, 158.5] |"),
        "{md}"
    );
    assert!(rows[1].starts_with("| ER | 1 | 100.0 |"), "{md}");
    for png in [
        "metrics.png",
        "R_er_seed0_heatmap.png",
        "R_t_stellar_seed1_curves.png",
    ] {
        assert!(p("plots").join(png).is_file(), "{png} missing: {err}");
    }
    // A file not named as `stellar run` names them is refused, naming it.
    std::fs::write(p("seed0.csv"), "stage,t1\n1,1\n").unwrap();
    let (ok, _, err) = stellar(&["metrics", "--by-variant", p("seed0.csv").to_str().unwrap()]);
    assert!(
        !ok && err.contains("seed0.csv") && err.contains("R_<variant>_seed<seed>.csv"),
        "{err}"
    );
}

#[test]
fn metrics_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "stage,a\n1,2.0\n").unwrap();
    let (ok, _, err) = stellar(&["metrics", bad.to_str().unwrap()]);
    assert!(!ok);
    assert!(err.contains("bad.csv") && err.contains("[0, 1]"), "{err}");
    let (ok, _, err) = stellar(&["metrics", "/nonexistent/R.csv"]);
    assert!(!ok && err.contains("/nonexistent/R.csv"), "{err}");
}

#[test]
fn config_prints_a_valid_resolved_preset() {
    let (ok, out, err) = stellar(&["config", "--preset", "paper"]);
    assert!(ok, "{err}");
    assert!(out.contains("width = 1024"), "{out}");
    let (ok, _, err) = stellar(&["config", "--preset", "nope"]);
    assert!(!ok && err.contains("nope"), "{err}");
}

#[test]
fn metrics_with_per_episode_values_print_intervals_and_paired_differences() {
    let dir = tempfile::tempdir().unwrap();
    // Two tasks, 20 rollouts per cell, two seeds per method. T-Stellar succeeds on every
    // rollout ER succeeds on plus 6 more of 20 in every cell of the last row (the same
    // evaluation seeds): paired, its Final SR is ahead by 30 points with an interval above 0.
    let wins = |n: usize| -> Vec<f64> { (0..20).map(|i| if i < n { 1.0 } else { 0.0 }).collect() };
    let write = |stem: &str, last: usize| {
        let samples = serde_json::json!({
            "measure": "success_rate",
            "tasks": ["a", "b"],
            "samples": [[wins(10), []], [wins(last), wins(last)]],
        });
        let mean = last as f64 / 20.0;
        std::fs::write(
            dir.path().join(format!("{stem}.csv")),
            format!("stage,a,b\n1,0.5,\n2,{mean},{mean}\n"),
        )
        .unwrap();
        std::fs::write(
            dir.path().join(format!("{stem}.samples.json")),
            samples.to_string(),
        )
        .unwrap();
    };
    write("R_t_stellar_seed0", 14);
    write("R_t_stellar_seed1", 16);
    write("R_er_seed0", 8);
    write("R_er_seed1", 10);
    let files: Vec<String> = [
        "R_t_stellar_seed0",
        "R_t_stellar_seed1",
        "R_er_seed0",
        "R_er_seed1",
    ]
    .iter()
    .map(|s| dir.path().join(format!("{s}.csv")).display().to_string())
    .collect();
    let mut args = vec!["metrics", "--by-variant"];
    args.extend(files.iter().map(String::as_str));
    let (ok, md, err) = stellar(&args);
    assert!(ok, "{err}");
    // T-Stellar's Final SR: (0.7 + 0.8) / 2 = 75%; over two seeds the Student-t interval is
    // 75 ± t(0.975, 1) * 5 = 75 ± 63.5 (scipy: t.ppf(0.975, 1) = 12.7062), and the bootstrap
    // (which cannot see past these two seeds) is the second table.
    assert!(md.contains("| T-Stellar | 2 | "), "{md}");
    assert!(md.contains("75.0 [11.5, 138.5]"), "{md}");
    assert!(md.contains("95% intervals over seeds (Student-t"), "{md}");
    assert!(md.contains("percentile-bootstrap intervals"), "{md}");
    let diff = md
        .lines()
        .find(|l| l.starts_with("| T-Stellar - ER"))
        .unwrap_or_else(|| panic!("no paired difference: {md}"));
    // Final SR differs by 75 - 45 = 30 points on both seeds: the t interval over the per-seed
    // differences is [30, 30], and the bootstrap's excludes 0 too.
    assert!(
        diff.trim_end().ends_with("* |") && diff.contains("30.0 [30.0, 30.0] *"),
        "{diff}"
    );
    // A samples file that does not average to its CSV is refused, naming it.
    std::fs::write(
        dir.path().join("R_er_seed1.csv"),
        "stage,a,b\n1,0.5,\n2,0.9,0.9\n",
    )
    .unwrap();
    let (ok, _, err) = stellar(&args);
    assert!(!ok);
    assert!(
        err.contains("R_er_seed1.samples.json") && err.contains("do not average"),
        "{err}"
    );
}
