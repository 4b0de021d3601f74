#!/usr/bin/env bash
# The CW10 benchmark of docs/RESULTS.md: 10 Meta-World tasks in Continual World's order, 50
# scripted-expert demonstrations each (state only), 1% replay, the cw10-cpu preset.
# Every (variant, seed) is one `stellar run` process; JOBS of them run side by side (each uses
# one torch thread), then `stellar metrics` summarises every variant over its seeds.
#
#   scripts/bench_cw10.sh [OUT=runs/cw10] [VARIANTS=er,wo_ks,t_stellar,ts_stellar,multitask] [SEEDS=0,1] [JOBS=2]
#
# A variant written `<variant>.<name>` runs with SETTINGS/<name>.toml (default
# docs/results/cw10/ablations: the preset with one setting changed, `t_stellar.no_know`,
# `t_stellar.sf_1e-3`, ...); its results are summarised under that name.
#
# Environment: SEQUENCE=val10 runs the validation sequence instead of CW10 (what settings are
# chosen on); SETTINGS=DIR the folder of `<name>.toml` settings; RESULTS=DIR copies each finished
# run's R file (and its samples) into DIR and commits them there at once, so a campaign that
# spans sessions keeps every run that finished.
#
# Resumable: rerun the same command after an interruption; finished runs are kept, interrupted
# ones resume from their last checkpoint.
# Logs: OUT/<variant>_seed<s>/log.txt; summary: OUT/summary.md and OUT/plots/ (metrics.png,
# every run's heatmap and curves).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
OUT="${1:-runs/cw10}"
SEQUENCE="${SEQUENCE:-cw10}"
SETTINGS="$(cd "${SETTINGS:-$ROOT/docs/results/cw10/ablations}" && pwd)"
RESULTS="${RESULTS:-}"
VARIANTS="${2:-er,wo_ks,t_stellar,ts_stellar,multitask}"
SEEDS="${3:-0,1}"
JOBS="${4:-2}"
source "$ROOT/scripts/env.sh"
"$ROOT/scripts/bootstrap.sh"
# STELLAR_BIN pins a binary (e.g. a copy made before further edits) instead of building one.
if [ -z "${STELLAR_BIN:-}" ]; then
  cargo build --release --quiet --manifest-path "$ROOT/Cargo.toml" -p stellar
fi
STELLAR="${STELLAR_BIN:-$CARGO_TARGET_DIR/release/stellar}"
DATA="$STELLAR_CACHE/datasets/${SEQUENCE}-50eps-state"
if [ ! -f "$DATA/meta/info.json" ]; then
  rm -rf "$DATA"
  "$STELLAR" export --tasks "$SEQUENCE" --episodes-per-task 50 --no-images --out "$DATA"
fi
if [ -n "$RESULTS" ]; then mkdir -p "$RESULTS"; RESULTS="$(cd "$RESULTS" && pwd)"; fi
export ROOT SETTINGS RESULTS SEQUENCE
mkdir -p "$OUT"
jobs_list=()
for v in ${VARIANTS//,/ }; do
  for s in ${SEEDS//,/ }; do
    jobs_list+=("$v $s")
  done
done
started=$(date +%s)
printf '%s\n' "${jobs_list[@]}" | xargs -P "$JOBS" -L 1 bash -c '
  v=$0; s=$1; dir="'"$OUT"'/${v}_seed${s}"; mkdir -p "$dir"
  base=${v%%.*}; settings=(--preset cw10-cpu)
  if [ "$base" != "$v" ]; then settings=(--config "$SETTINGS/${v#*.}.toml"); fi
  # Resumable: a finished (variant, seed) is not run again; an interrupted one continues
  # from its last checkpoint.
  if [ -f "$dir/R_${v}_seed${s}.csv" ]; then echo "$v seed $s: done before, kept"; exit 0; fi
  resume=""
  if [ -d "$dir/checkpoints" ]; then
    # The multitask bound has no task boundary to resume at: it starts again.
    if [ "$v" = multitask ]; then rm -rf "$dir"; mkdir -p "$dir"; else resume="--resume"; fi
  fi
  t0=$(date +%s)
  if "'"$STELLAR"'" run "${settings[@]}" --dataset "'"$DATA"'" --variants "$base" --seeds "$s" --out "$dir" $resume >> "$dir/log.txt" 2>&1; then
    if [ "$base" != "$v" ]; then
      # Under the ablation'"'"'s name, for `stellar metrics --by-variant`.
      cp "$dir/R_${base}_seed${s}.samples.json" "$dir/R_${v}_seed${s}.samples.json"
      cp "$dir/R_${base}_seed${s}.csv" "$dir/R_${v}_seed${s}.csv"
    fi
    echo "$v seed $s: done in $(( $(date +%s) - t0 )) s"
    if [ -n "$RESULTS" ]; then
      cp "$dir/R_${v}_seed${s}.csv" "$dir/R_${v}_seed${s}.samples.json" "$RESULTS/"
      cp "$dir/metrics.md" "$RESULTS/metrics_${v}_seed${s}.md"
      # Only these files, whatever else is staged; a busy index lock is waited out.
      for try in 1 2 3 4 5; do
        if git -C "$ROOT" add -- "$RESULTS/R_${v}_seed${s}.csv" "$RESULTS/R_${v}_seed${s}.samples.json" "$RESULTS/metrics_${v}_seed${s}.md" &&
           git -C "$ROOT" commit -q -m "results: $SEQUENCE $v seed $s" -- "$RESULTS/R_${v}_seed${s}.csv" "$RESULTS/R_${v}_seed${s}.samples.json" "$RESULTS/metrics_${v}_seed${s}.md"; then
          break
        fi
        sleep 7
      done
    fi
  else
    echo "$v seed $s: FAILED (see $dir/log.txt)"; tail -5 "$dir/log.txt"
  fi'
echo "all runs: $(( $(date +%s) - started )) s wall with $JOBS jobs"
{
  echo "# $SEQUENCE ($(basename "$SETTINGS") settings over the cw10-cpu preset)"
  echo
  # Every R file under OUT, in VARIANTS order: one row per variant over its seeds;
  # plots/metrics.png compares them.
  files=()
  for v in ${VARIANTS//,/ }; do
    for f in "$OUT"/"${v}"_seed*/R_"${v}"_seed*.csv; do
      [ -f "$f" ] && files+=("$f")
    done
  done
  "$STELLAR" metrics --by-variant "${files[@]}" --plot "$OUT/plots"
} | tee "$OUT/summary.md"
