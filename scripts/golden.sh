#!/usr/bin/env bash
# Golden values of the continual pipeline: R, and every checkpoint's manifest (the rows of R and
# each file's size and FNV-1a hash: policy weights, knowledge.json, skills.json, replay), plus the
# final knowledge.json of every run, for the dataflow tests to compare against
# (tests/golden/README.md: made first by main at 5325f31, the graph of two operators, before the
# dataflow was rewritten stage by stage; made again when training became resumable inside a
# task).
#
#   scripts/golden.sh [STELLAR_BINARY] [OUT_DIR]     (default: the debug build, tests/golden)
#   GOLDEN_SETTINGS=e2e scripts/golden.sh ...        (only some settings; default "e2e demo")
#   GOLDEN_VARIANTS=t_stellar ...                    (the e2e setting's variants; default all three)
#
# The e2e setting runs pinned to CPU-independent numerics (scripts/portable-numerics.sh), so its
# values reproduce bit for bit on any x86-64 CPU; the demo setting runs as `stellar demo` does,
# on the CPU's own kernels, so its values hold for the CPU that made them (tests/golden/README.md).
#
# Check a build against the committed values:
#   scripts/golden.sh "$CARGO_TARGET_DIR/debug/stellar" /tmp/golden-new
#   python3 scripts/python/golden_compare.py tests/golden /tmp/golden-new
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
ROOT="$(pwd)"
BIN="${1:-$CARGO_TARGET_DIR/debug/stellar}"
OUT="${2:-tests/golden}"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
mkdir -p "$OUT"

keep() { # keep RUN_DIR SETTING: R files, manifests, final knowledge state
  local run="$1" dst="$OUT/$2"
  rm -rf "$dst"; mkdir -p "$dst"
  cp "$run"/R_*.csv "$dst/"
  for ck in "$run"/checkpoints/*/; do
    local name; name="$(basename "$ck")"
    for t in "$ck"task_*/; do
      local tdst="$dst/$name/$(basename "$t")"
      mkdir -p "$tdst"
      cp "$t/manifest.json" "$tdst/"
      # safetensors headers list metadata in hash-map order: digest the content instead.
      (cd "$t" && python3 "$ROOT/scripts/python/tensor_digest.py" *.safetensors) > "$tdst/tensors.sha256"
    done
    local last; last="$(cat "$ck/latest")"
    if [[ -f "$ck/$last/knowledge.json" ]]; then
      gzip -9 -n -c "$ck/$last/knowledge.json" > "$dst/$name/knowledge.final.json.gz"
    fi
  done
}

SETTINGS="${GOLDEN_SETTINGS:-e2e demo}"

# 1. The e2e setting (tests/tests/continual.rs): the first 2 CW10 tasks, 2 demos each with two
#    64x64 cameras, 12 steps per task, updates at steps 0, 5, 10, one 20-step rollout per task.
cat > "$WORK/tiny.toml" <<'TOML'
preset = "cpu-small"
[train]
steps_per_task = 12
batch_size = 8
n_dp = 5
n_max = 12
k_know = 64
[eval]
episodes_per_task = 1
max_steps = 20
TOML
if [[ " $SETTINGS " == *" e2e "* ]]; then (
  source scripts/portable-numerics.sh
  "$BIN" export --tasks hammer-v3,push-wall-v3 --episodes-per-task 2 --out "$WORK/cw2"
  "$BIN" run --dataset "$WORK/cw2" --config "$WORK/tiny.toml" \
    --variants "${GOLDEN_VARIANTS:-t_stellar,ts_stellar,er}" --seeds 0 --out "$WORK/e2e" --rerun none
  keep "$WORK/e2e" e2e
) fi

# 2. The demo (`stellar demo`): 3 CW10 tasks, 50 state-only demos each, cw10-cpu, T-Stellar and ER.
if [[ " $SETTINGS " == *" demo "* ]]; then
  "$BIN" demo --dataset "$WORK/cw3" --out "$WORK/demo" --rerun none
  keep "$WORK/demo" demo
fi
echo "golden values in $OUT"
