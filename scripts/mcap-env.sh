#!/usr/bin/env bash
# Creates (when absent) a Python environment of independent MCAP writers: the PyPI `rosbags`
# package (rosbag2 in MCAP, pure Python) and `mcap` + `mcap-ros2-support` (the Foxglove
# reference writer), with the zstd / lz4 chunk codecs and numpy / pillow for camera images.
# scripts/python/write_mcap_fixtures.py runs in it to make the recordings under
# datasets/mcap/tests/fixtures/ that stellar-mcap's tests read; the regeneration test calls
# this script. Kept apart from the project's venv so these pins move on their own.
# Idempotent: a second run finds the stamp and returns at once. Prints the python to use.
set -euo pipefail

CACHE="${STELLAR_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/stellar}"
VENV="$CACHE/mcap-venv"
STAMP="$VENV/.stellar-mcap-v1"
PYTHON="${PYTHON:-python3}"
PACKAGES=(
  "rosbags==0.11.9"
  "mcap==1.6.0"
  "mcap-ros2-support==0.6.0"
  "zstandard==0.25.0"
  "lz4==4.4.5"
  "numpy"
  "pillow==13.0.0"
)

mkdir -p "$CACHE"
# Tests of one binary run in parallel and may call this at once: one installs, the others wait.
exec 9>"$CACHE/mcap-venv.lock"
flock 9

if [[ -f "$STAMP" ]] && [[ "$(cat "$STAMP")" == "${PACKAGES[*]}" ]]; then
  echo "$VENV/bin/python"
  exit 0
fi
if [[ ! -x "$VENV/bin/python" ]]; then
  echo "mcap env: creating $VENV" >&2
  "$PYTHON" -m venv "$VENV"
fi
echo "mcap env: installing ${PACKAGES[*]} (first time: under a minute)" >&2
"$VENV/bin/python" -m pip install --disable-pip-version-check -q "${PACKAGES[@]}" >&2
"$VENV/bin/python" -c "import rosbags.rosbag2, mcap_ros2.writer, zstandard, lz4.frame, PIL, numpy" >&2
echo "${PACKAGES[*]}" > "$STAMP"
echo "$VENV/bin/python"
