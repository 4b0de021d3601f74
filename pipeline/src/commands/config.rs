//! `stellar config`: show and check configurations.

use std::path::PathBuf;

use crate::config::{PRESETS, StellarConfig, Variant};

/// Arguments of `stellar config`.
#[derive(Debug, clap::Args)]
pub struct ConfigArgs {
    /// A shipped preset to print (cpu-small, paper).
    #[arg(long, conflicts_with = "config")]
    pub preset: Option<String>,
    /// A configuration file to validate and print with its preset resolved.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// List the shipped presets instead.
    #[arg(long)]
    pub list: bool,
}

/// Runs `stellar config`.
pub fn run(args: &ConfigArgs) -> anyhow::Result<()> {
    if args.list {
        for (name, _) in PRESETS {
            println!("{name}");
        }
        return Ok(());
    }
    let config = match (&args.preset, &args.config) {
        (_, Some(path)) => StellarConfig::from_file(path)?,
        (Some(name), None) => StellarConfig::preset(name)?,
        (None, None) => StellarConfig::preset("cpu-small")?,
    };
    print!("{}", config.to_toml());
    print!("{}", variants_note(&config));
    Ok(())
}

/// TOML comments naming what every variant's routers see and what it replays with `config`
/// (`stellar run --variants` picks among them).
pub fn variants_note(config: &StellarConfig) -> String {
    let mut out = String::from(
        "\n# What each variant routes on and replays with this configuration (`--variants`):\n",
    );
    for v in Variant::all() {
        out.push_str(&format!(
            "#   {:<11} {:<11} routers see {:<30} replays {}; learns {}\n",
            v.slug(),
            v.label(),
            v.router_input(config.routing),
            v.replay_note(config.train.replay_fraction),
            v.learns_note()
        ));
    }
    out
}
