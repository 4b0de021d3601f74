//! `stellar config`: show and check configurations.

use std::path::PathBuf;

use crate::config::{PRESETS, StellarConfig};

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
    Ok(())
}
