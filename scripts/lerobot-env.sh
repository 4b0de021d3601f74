#!/usr/bin/env bash
# Creates (when absent) an environment of its own for LeRobot's dataset loader, used by the
# tests that load Stellar-written datasets with `lerobot.datasets.lerobot_dataset.LeRobotDataset`.
# lerobot does not install next to the project's torch==2.15.0 / rerun-sdk==0.36.3 (see
# datasets/lerobot/python/check_v3.py), hence a second venv. CPU-only torch wheels are not on
# the package registries reachable here, so pip takes the torch lerobot pins (torch 2.10 with
# its CUDA libraries, ~4 GB, a few minutes the first time).
# Idempotent: a second run finds the stamp and returns at once. Prints the python to use.
set -euo pipefail

CACHE="${STELLAR_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/stellar}"
VENV="$CACHE/lerobot-venv"
STAMP="$VENV/.stellar-lerobot-v1"
PYTHON="${PYTHON:-python3}"
PACKAGES=("lerobot==0.4.4")

mkdir -p "$CACHE"
# Tests of one binary run in parallel and may call this at once: one installs, the others wait.
exec 9>"$CACHE/lerobot-venv.lock"
flock 9

if [[ -f "$STAMP" ]] && [[ "$(cat "$STAMP")" == "${PACKAGES[*]}" ]]; then
  echo "$VENV/bin/python"
  exit 0
fi
if [[ ! -x "$VENV/bin/python" ]]; then
  echo "lerobot env: creating $VENV" >&2
  "$PYTHON" -m venv "$VENV"
fi
echo "lerobot env: installing ${PACKAGES[*]} (first time: a few minutes, ~4 GB)" >&2
"$VENV/bin/python" -m pip install --disable-pip-version-check -q "${PACKAGES[@]}" >&2
"$VENV/bin/python" -c "import lerobot.datasets.lerobot_dataset" >&2
echo "${PACKAGES[*]}" > "$STAMP"
echo "$VENV/bin/python"
