#!/usr/bin/env bash
# Installs what Stellar's HDF5 readers need and prints the python of an independent HDF5
# writer: Debian's libhdf5 (libhdf5-dev, which stellar-hdf5 links through hdf5-metno, found by
# pkg-config) and a Python environment with h5py, the reference HDF5 writer, in which
# datasets/hdf5/python/write_fixtures.py writes the LIBERO-, robomimic- and AgiBot World-layout
# files the tests read. Kept apart from the project's venv so these pins move on their own.
# Idempotent: a second run finds the package and the stamp and returns at once.
set -euo pipefail

CACHE="${STELLAR_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/stellar}"
VENV="$CACHE/hdf5-venv"
STAMP="$VENV/.stellar-hdf5-v1"
PYTHON="${PYTHON:-python3}"
PACKAGES=(
  "h5py==3.14.0"
  "numpy"
)

mkdir -p "$CACHE"
# Tests of one binary run in parallel and may call this at once: one installs, the others wait.
exec 9>"$CACHE/hdf5-env.lock"
flock 9

if ! dpkg -s libhdf5-dev >/dev/null 2>&1 || ! command -v pkg-config >/dev/null; then
  echo "hdf5 env: installing libhdf5-dev and pkg-config (Debian)" >&2
  SUDO=""
  if [[ "$(id -u)" != 0 ]]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq >&2
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libhdf5-dev pkg-config >&2
fi

if [[ -f "$STAMP" ]] && [[ "$(cat "$STAMP")" == "${PACKAGES[*]}" ]]; then
  echo "$VENV/bin/python"
  exit 0
fi
if [[ ! -x "$VENV/bin/python" ]]; then
  echo "hdf5 env: creating $VENV" >&2
  "$PYTHON" -m venv "$VENV"
fi
echo "hdf5 env: installing ${PACKAGES[*]} (first time: under a minute)" >&2
"$VENV/bin/python" -m pip install --disable-pip-version-check -q "${PACKAGES[@]}" >&2
"$VENV/bin/python" -c "import h5py, numpy" >&2
echo "${PACKAGES[*]}" > "$STAMP"
echo "$VENV/bin/python"
