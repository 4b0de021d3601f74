//! `stellar knowledge`: fit the knowledge space (DPMM or HDP, memoVB with moves) to latents
//! from a file, offline, and write the fitted model as JSON. All logic is in
//! `stellar-knowledge`; this file only maps flags to its config.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use stellar_knowledge::io::{LatentFormat, read_latents, read_matrix};
use stellar_knowledge::{FitMode, KnowledgeConfig, ModelKind, ObsKind, fit_latents};

/// Latent file formats.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum FormatArg {
    /// Comma-separated values (optional header line).
    Csv,
    /// NumPy .npy (2-D, f64/f32/i64/i32).
    Npy,
}

/// Knowledge-space models.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ModelArg {
    /// Dirichlet-process mixture (T-Stellar).
    Dpmm,
    /// Hierarchical DP topic model (TS-Stellar); needs --group-column.
    Hdp,
}

/// Observation models.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ObsArg {
    /// Diagonal Gaussian components (bnpy DiagGauss).
    Diag,
    /// Full-covariance Gaussian components (bnpy Gauss).
    Full,
}

/// Arguments of `stellar knowledge`.
#[derive(clap::Args, Debug)]
pub struct KnowledgeArgs {
    /// Latents file: one latent per row (.csv or .npy).
    pub input: PathBuf,
    /// File format (default: from the extension).
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
    /// Column holding each latent's group (task or episode) for the HDP: a CSV header name or a
    /// 0-based column index.
    #[arg(long)]
    pub group_column: Option<String>,
    /// Model.
    #[arg(long, value_enum, default_value = "dpmm")]
    pub model: ModelArg,
    /// Observation model.
    #[arg(long, value_enum, default_value = "diag")]
    pub obs: ObsArg,
    /// Stick-breaking concentration gamma0.
    #[arg(long, default_value_t = 5.0)]
    pub gamma0: f64,
    /// Prior covariance scale sF (E[Sigma] = sF * I).
    #[arg(long, default_value_t = 1e-5)]
    pub sf: f64,
    /// Prior precision scale kappa0 of the component means.
    #[arg(long, default_value_t = 1e-4)]
    pub kappa0: f64,
    /// Fewest points of a component born by a birth move (default 10 for dpmm, 30 for hdp).
    #[arg(long)]
    pub birth_threshold: Option<usize>,
    /// memoVB batches.
    #[arg(long, default_value_t = 5)]
    pub batches: usize,
    /// memoVB laps (at most; stops early when converged).
    #[arg(long, default_value_t = 10)]
    pub laps: usize,
    /// Turn birth / merge / delete moves off.
    #[arg(long)]
    pub no_moves: bool,
    /// Instead of memoVB: N full-batch VB iterations from --init-resp (DPMM only).
    #[arg(long, requires = "init_resp")]
    pub vb_iters: Option<usize>,
    /// Initial responsibilities (N x K, .csv or .npy, rows summing to 1) for --vb-iters.
    #[arg(long, requires = "vb_iters")]
    pub init_resp: Option<PathBuf>,
    /// Seed of the birth proposals.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where to write the fitted model (JSON).
    #[arg(long, default_value = "model.json")]
    pub out: PathBuf,
}

/// Runs `stellar knowledge`.
pub fn run(args: &KnowledgeArgs) -> anyhow::Result<()> {
    let format = args.format.map(|f| match f {
        FormatArg::Csv => LatentFormat::Csv,
        FormatArg::Npy => LatentFormat::Npy,
    });
    let latents = read_latents(&args.input, format, args.group_column.as_deref())
        .with_context(|| format!("reading latents from {}", args.input.display()))?;
    let cfg = KnowledgeConfig {
        model: match args.model {
            ModelArg::Dpmm => ModelKind::Dpmm,
            ModelArg::Hdp => ModelKind::Hdp,
        },
        obs: match args.obs {
            ObsArg::Diag => ObsKind::Diag,
            ObsArg::Full => ObsKind::Full,
        },
        gamma0: args.gamma0,
        sf: args.sf,
        kappa0: args.kappa0,
        birth_threshold: args.birth_threshold,
        batches: args.batches,
        laps: args.laps,
        moves: !args.no_moves,
        seed: args.seed,
        ..KnowledgeConfig::default()
    };
    cfg.validate().context("invalid knowledge-space flags")?;
    let mode = match (args.vb_iters, &args.init_resp) {
        (Some(iters), Some(path)) => FitMode::FullBatch {
            iters,
            init_resp: read_matrix(path)
                .with_context(|| format!("reading --init-resp {}", path.display()))?,
        },
        _ => FitMode::Memoized,
    };
    let start = Instant::now();
    let report = fit_latents(&cfg, &latents, mode).context("fitting the knowledge space")?;
    let secs = start.elapsed().as_secs_f64();
    std::fs::write(&args.out, report.to_json()?)
        .with_context(|| format!("writing {}", args.out.display()))?;
    print!("{}", report.summary());
    println!("fitted in {secs:.3} s; wrote {}", args.out.display());
    Ok(())
}
