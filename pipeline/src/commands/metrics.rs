//! `stellar metrics`: FWT / NBT / AUC / Final SR from success-matrix CSV files, with 95%
//! bootstrap intervals and paired differences between methods where the per-episode values
//! `stellar run` writes beside each CSV (`R_<variant>_seed<s>.samples.json`) are there.

use std::path::{Path, PathBuf};

use stellar_report::{
    ClMetrics, MetricSummary, RunSamples, SuccessMatrix, differences_markdown, matrix_markdown,
    metric_bars_title, metrics_csv, metrics_markdown, plot_metric_bars, plot_run, read_csv,
};

use crate::run::{intervals, pairwise};

/// The samples file `stellar run` writes beside a CSV, read when it is there and matches it.
fn samples_of(csv: &Path, r: &SuccessMatrix) -> anyhow::Result<Option<RunSamples>> {
    let path = csv.with_extension("samples.json");
    if !path.exists() {
        return Ok(None);
    }
    let samples = RunSamples::read(&path)?;
    if samples.matrix().ok().as_ref() != Some(r) {
        anyhow::bail!(
            "{}: its per-episode values do not average to the matrix in {}",
            path.display(),
            csv.display()
        );
    }
    Ok(Some(samples))
}

/// Output formats of `stellar metrics`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum MetricsFormat {
    /// A markdown table, in percent.
    Markdown,
    /// CSV, rates in [0, 1].
    Csv,
    /// JSON with per-seed values and the summary.
    Json,
}

/// Arguments of `stellar metrics`.
#[derive(Debug, clap::Args)]
pub struct MetricsArgs {
    /// Success matrices as CSV, one row per learning stage, one column per task; one file per seed.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Name of the method in the table.
    #[arg(long, default_value = "run", conflicts_with = "by_variant")]
    pub method: String,
    /// One row per variant, taken from the file names `stellar run` writes
    /// (`R_<variant>_seed<seed>.csv`); with `--plot`, also `metrics.png` comparing them.
    #[arg(long)]
    pub by_variant: bool,
    /// Output format.
    #[arg(long, value_enum, default_value = "markdown")]
    pub format: MetricsFormat,
    /// Also print each success matrix (markdown format only).
    #[arg(long)]
    pub show_matrix: bool,
    /// Write a heatmap and the success curves of each matrix as PNGs into this folder.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
}

/// The variant a `stellar run` result file belongs to: `R_<variant>_seed<seed>.csv` gives the
/// variant's label (its slug when it is not one Stellar knows).
fn variant_of(path: &Path) -> anyhow::Result<String> {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let slug = stem
        .strip_prefix("R_")
        .and_then(|rest| rest.rsplit_once("_seed").map(|(v, _)| v.to_string()))
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{}: --by-variant needs files named R_<variant>_seed<seed>.csv, as `stellar run` writes them",
                path.display()
            )
        })?;
    Ok(crate::commands::run::parse_variant(&slug)
        .map(|v| v.label().to_string())
        .unwrap_or(slug))
}

/// Runs `stellar metrics`.
pub fn run(args: &MetricsArgs) -> anyhow::Result<()> {
    // (method, its files and matrices), in order of first appearance.
    let mut groups: Vec<(String, Vec<(PathBuf, SuccessMatrix)>)> = Vec::new();
    for path in &args.files {
        let r = read_csv(path)?;
        let method = if args.by_variant {
            variant_of(path)?
        } else {
            args.method.clone()
        };
        let at = match groups.iter().position(|(m, _)| *m == method) {
            Some(i) => i,
            None => {
                groups.push((method, Vec::new()));
                groups.len() - 1
            }
        };
        let (method, files) = &mut groups[at];
        if let Some((first_path, first)) = files.first()
            && first.stages() != r.stages()
        {
            anyhow::bail!(
                "{}: {} learning stages, but {} ({method}) has {}; seeds must cover the same tasks",
                path.display(),
                r.stages(),
                first_path.display(),
                first.stages()
            );
        }
        files.push((path.clone(), r));
    }
    let mut table = Vec::with_capacity(groups.len());
    let mut sampled: Vec<(String, Vec<RunSamples>)> = Vec::new();
    for (method, files) in &groups {
        let per_seed: Vec<ClMetrics> = files
            .iter()
            .map(|(_, r)| ClMetrics::from_matrix(r))
            .collect();
        let mut summary = MetricSummary::over_seeds(&per_seed)
            .ok_or_else(|| anyhow::anyhow!("no success matrices given"))?;
        let samples: Option<Vec<RunSamples>> = files
            .iter()
            .map(|(p, r)| samples_of(p, r))
            .collect::<anyhow::Result<Vec<_>>>()?
            .into_iter()
            .collect();
        if let Some(samples) = samples {
            summary.ci = intervals(&samples);
            sampled.push((method.clone(), samples));
        }
        table.push((method.clone(), summary, per_seed));
    }
    let differences = pairwise(&sampled);
    if let Some(dir) = &args.plot {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("creating {}: {e}", dir.display()))?;
        for (method, files) in &groups {
            for (path, r) in files {
                let stem = path
                    .file_stem()
                    .map_or("R".into(), |s| s.to_string_lossy().into_owned());
                for file in plot_run(r, method, &stem, dir, &stem)? {
                    eprintln!("wrote {}", file.display());
                }
            }
        }
        if args.by_variant {
            let rows: Vec<(String, MetricSummary)> =
                table.iter().map(|(m, s, _)| (m.clone(), *s)).collect();
            let bars = dir.join("metrics.png");
            plot_metric_bars(&rows, metric_bars_title(&rows), &bars)?;
            eprintln!("wrote {}", bars.display());
        }
    }
    match args.format {
        MetricsFormat::Markdown => {
            let mut rows = Vec::new();
            for ((method, files), (_, summary, per_seed)) in groups.iter().zip(&table) {
                if args.show_matrix {
                    for (path, r) in files {
                        println!("{}\n\n{}", path.display(), matrix_markdown(r));
                    }
                }
                if per_seed.len() > 1 && !args.by_variant {
                    for ((path, _), m) in files.iter().zip(per_seed) {
                        let one = MetricSummary::over_seeds(std::slice::from_ref(m))
                            .ok_or_else(|| anyhow::anyhow!("empty seed"))?;
                        rows.push((format!("{method} ({})", path.display()), one));
                    }
                }
                rows.push((method.clone(), *summary));
            }
            print!("{}", metrics_markdown(&rows));
            if !differences.is_empty() {
                print!(
                    "\nPaired differences:\n\n{}",
                    differences_markdown(&differences)
                );
            }
        }
        MetricsFormat::Csv => {
            let rows: Vec<(String, MetricSummary)> =
                table.iter().map(|(m, s, _)| (m.clone(), *s)).collect();
            print!("{}", metrics_csv(&rows));
        }
        MetricsFormat::Json => {
            let values: Vec<String> = table
                .iter()
                .map(|(m, s, per_seed)| serde_json_like(m, per_seed, s))
                .collect();
            match values.as_slice() {
                [one] => println!("{one}"),
                many => println!("[{}]", many.join(",")),
            }
        }
    }
    Ok(())
}

/// A small JSON rendering (keeps serde_json out of this crate's dependencies).
fn serde_json_like(method: &str, per_seed: &[ClMetrics], s: &MetricSummary) -> String {
    // An undefined metric (NaN: FWT / NBT of the multitask bound) is JSON null.
    let num = |v: f64| {
        if v.is_nan() {
            "null".to_string()
        } else {
            v.to_string()
        }
    };
    let m = |x: &ClMetrics| {
        format!(
            "{{\"fwt\":{},\"nbt\":{},\"auc\":{},\"final_sr\":{}}}",
            num(x.fwt),
            num(x.nbt),
            num(x.auc),
            num(x.final_sr)
        )
    };
    let seeds: Vec<String> = per_seed.iter().map(m).collect();
    format!(
        "{{\"method\":{method:?},\"seeds\":[{}],\"mean\":{},\"std\":{}}}",
        seeds.join(","),
        m(&s.mean),
        m(&s.std)
    )
}
