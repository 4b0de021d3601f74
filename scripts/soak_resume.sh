#!/usr/bin/env bash
# Random-kill soak of exact resume (a benchmark, not a CI test): one uninterrupted run, then the
# same run killed with SIGKILL at random moments and resumed with --resume until it finishes;
# the R and every task checkpoint's tensors must equal the uninterrupted run's.
#
#   scripts/soak_resume.sh [KILLS] [VARIANT]        (default: 8 kills, t_stellar)
#
# Prints each kill (after how many seconds, and which checkpoint `latest` named then) and the
# verdict. Needs a built binary (scripts/stellar builds the release one).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
KILLS="${1:-8}"
VARIANT="${2:-t_stellar}"
BIN="${STELLAR_BIN:-$CARGO_TARGET_DIR/release/stellar}"
[[ -x "$BIN" ]] || cargo build --release -p stellar
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
cat > "$WORK/soak.toml" <<'TOML'
preset = "cpu-small"
[train]
steps_per_task = 60
batch_size = 8
n_dp = 10
n_max = 60
k_know = 64
torch_threads = 1
checkpoint_every = 7
[eval]
episodes_per_task = 1
max_steps = 20
TOML
"$BIN" export --tasks drawer-close-v3,reach-v3,window-close-v3 --episodes-per-task 3 --no-images \
  --out "$WORK/data" > /dev/null
args=(run --dataset "$WORK/data" --config "$WORK/soak.toml" --variants "$VARIANT" --seeds 0 --rerun none)
start=$(date +%s.%N)
"$BIN" "${args[@]}" --out "$WORK/full" > "$WORK/full.log" 2>&1
full_s=$(echo "$(date +%s.%N) - $start" | bc)
echo "uninterrupted run: ${full_s} s"
ck="checkpoints/${VARIANT}_seed0"
kills=0
first=1
while true; do
  extra=()
  [[ $first -eq 0 ]] && extra=(--resume)
  "$BIN" "${args[@]}" --out "$WORK/soak" "${extra[@]}" >> "$WORK/soak.log" 2>&1 &
  pid=$!
  first=0
  if [[ $kills -lt $KILLS ]]; then
    delay=$(python3 -c "import random; print(round(random.uniform(0.5, $full_s * 0.6), 2))")
    sleep "$delay"
    if kill -9 "$pid" 2> /dev/null; then
      wait "$pid" 2> /dev/null || true
      kills=$((kills + 1))
      echo "kill $kills after ${delay} s: latest = $(cat "$WORK/soak/$ck/latest" 2> /dev/null || echo none)"
      continue
    fi
  fi
  wait "$pid"
  break
done
ok=1
if ! cmp -s "$WORK/full/R_${VARIANT}_seed0.csv" "$WORK/soak/R_${VARIANT}_seed0.csv"; then
  echo "R differs"; ok=0
fi
for t in "$WORK/full/$ck"/task_*/; do
  name=$(basename "$t")
  a=$(cd "$t" && python3 "$OLDPWD/scripts/python/tensor_digest.py" *.safetensors)
  b=$(cd "$WORK/soak/$ck/$name" && python3 "$OLDPWD/scripts/python/tensor_digest.py" *.safetensors)
  if [[ "$a" != "$b" ]]; then echo "$name: tensors differ"; ok=0; fi
  if [[ -f "$t/knowledge.json" ]] && ! cmp -s "$t/knowledge.json" "$WORK/soak/$ck/$name/knowledge.json"; then
    echo "$name: knowledge.json differs"; ok=0
  fi
done
if [[ $ok -eq 1 ]]; then
  echo "soak: $kills kills, resumed to the uninterrupted run's R and tensors"
else
  echo "soak: FAILED"; exit 1
fi
