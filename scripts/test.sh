#!/usr/bin/env bash
# Runs every test of the workspace. First run on a fresh machine: creates the Python
# environment (torch, rerun-sdk, metaworld, MiniLM) in ~/.cache/stellar and builds libtorch
# bindings; later runs reuse both caches.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
scripts/bootstrap.sh
# --no-fail-fast: every test binary runs even when one fails, so the report names every failure;
# cargo still exits non-zero when any test failed.
cargo test --workspace --no-fail-fast "$@"
