//! Shared test set-up: the project's Python environment is required (CI bootstraps it).

use anyhow::{Result, bail};
use stellar_sim::SimConfig;

/// Meta-World config using `$STELLAR_VENV/bin/python`; a clear error when it is missing.
pub fn metaworld(cameras: bool) -> Result<SimConfig> {
    let Some(v) = std::env::var_os("STELLAR_VENV") else {
        bail!("STELLAR_VENV is not set: run scripts/bootstrap.sh, then `source scripts/env.sh`");
    };
    let py = std::path::PathBuf::from(v).join("bin/python");
    if !py.exists() {
        bail!("{} missing: run scripts/bootstrap.sh", py.display());
    }
    let mut cfg = SimConfig::metaworld();
    cfg.python = py;
    if !cameras {
        cfg = cfg.state_only();
    }
    Ok(cfg)
}
