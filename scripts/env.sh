# Sourced by the repo's scripts: where the caches live and how cargo finds libtorch.
# Caches sit outside the clone so CI runs and later sessions reuse them.
STELLAR_CACHE="${STELLAR_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/stellar}"
export STELLAR_CACHE
export STELLAR_VENV="$STELLAR_CACHE/venv"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$STELLAR_CACHE/target}"
# tch's torch-sys links the libtorch inside PyPI torch found through this python.
export LIBTORCH_USE_PYTORCH=1
export PYTHON_SYS_EXECUTABLE="$STELLAR_VENV/bin/python"
export PATH="$STELLAR_VENV/bin:$PATH"
# The Meta-World server script of this checkout (binaries may outlive the checkout they were built in).
STELLAR_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export STELLAR_SIM_SERVER="${STELLAR_SIM_SERVER:-$STELLAR_ROOT/datasets/sim/python/stellar_sim_server.py}"
# Headless rerun and MuJoCo: no analytics, no display.
export XDG_CONFIG_HOME="${XDG_CONFIG_HOME:-$STELLAR_CACHE/config}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
