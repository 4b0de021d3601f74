#!/usr/bin/env bash
# Runs every test of the workspace. First run on a fresh machine: creates the Python
# environment (torch, rerun-sdk, metaworld, MiniLM) in ~/.cache/stellar and builds libtorch
# bindings; later runs reuse both caches.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
scripts/bootstrap.sh
cargo test --workspace "$@"
