#!/usr/bin/env bash
# The live Rerun view in a browser, checked: starts Rerun's web viewer (`rerun --serve-web`, from
# rerun-sdk in the project's environment), streams a short `stellar run` into it live, takes a
# headless-Chromium screenshot of the viewer (Playwright on Debian's chromium) and checks that
# the knowledge components' palette colours are on it.
#
#   scripts/rerun_web_check.sh [OUT=runs/web-check]
#
# Installs what it needs on first use: Debian's chromium (apt) and playwright-core (npm) in
# $STELLAR_CACHE/webcheck. Writes OUT/viewer.png and prints the colour counts.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
OUT="$(mkdir -p "${1:-runs/web-check}" && cd "${1:-runs/web-check}" && pwd)"
source "$ROOT/scripts/env.sh"
"$ROOT/scripts/bootstrap.sh"
if ! command -v chromium >/dev/null; then
  echo "rerun_web_check: installing Debian's chromium" >&2
  apt-get install -y -q chromium >/dev/null
fi
WEB="$STELLAR_CACHE/webcheck"
if [ ! -f "$WEB/node_modules/playwright-core/index.mjs" ]; then
  mkdir -p "$WEB"
  (cd "$WEB" && npm init -y >/dev/null && npm install --no-audit --no-fund -q playwright-core@1 >/dev/null)
fi
cargo build --quiet --manifest-path "$ROOT/Cargo.toml" -p stellar --bin stellar
STELLAR="$CARGO_TARGET_DIR/debug/stellar"
RERUN="$STELLAR_CACHE/venv/bin/rerun"
PY="$STELLAR_CACHE/venv/bin/python"
free_port() { "$PY" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
WEB_PORT=$(free_port); GRPC_PORT=$(free_port)

work=$(mktemp -d)
trap 'kill "$viewer" 2>/dev/null || true; rm -rf "$work"' EXIT
"$RERUN" --serve-web --bind 127.0.0.1 --web-viewer-port "$WEB_PORT" --port "$GRPC_PORT" > "$OUT/viewer.log" 2>&1 &
viewer=$!
for _ in $(seq 100); do curl -sf "http://127.0.0.1:$WEB_PORT/" >/dev/null && break; sleep 0.1; done

# Three tasks of the validation sequence, a few demonstrations, a short run: enough for the
# knowledge space to hold several components.
"$STELLAR" export --tasks reach-v3,drawer-close-v3,button-press-v3 --episodes-per-task 8 \
  --no-images --out "$work/data" > "$OUT/export.log"
cat > "$work/run.toml" <<'TOML'
preset = "cw10-cpu"
[train]
steps_per_task = 150
n_dp = 40
n_max = 120
k_know = 128
[eval]
episodes_per_task = 2
max_steps = 100
workers = 1
TOML
URL="rerun+http://127.0.0.1:$GRPC_PORT/proxy"
echo "rerun_web_check: training into the live viewer (http://127.0.0.1:$WEB_PORT/?url=$URL)"
"$STELLAR" run --config "$work/run.toml" --dataset "$work/data" --variants t_stellar --seeds 0 \
  --out "$work/run" --rerun "$URL" > "$OUT/run.log" 2>&1
K=$("$PY" -c 'import json,sys; d=sys.argv[1]; l=open(d+"/latest").read().strip(); print(json.load(open(d+"/"+l+"/knowledge.json"))["total"]["n"]["dim"][0])' \
  "$work/run/checkpoints/t_stellar_seed0")
echo "rerun_web_check: the run ended with K = $K knowledge components"

ENC=$("$PY" -c 'import sys, urllib.parse; print(urllib.parse.quote(sys.argv[1], safe=""))' "$URL")
PLAYWRIGHT="$WEB/node_modules/playwright-core/index.mjs" \
  node "$ROOT/scripts/web/screenshot.mjs" "http://127.0.0.1:$WEB_PORT/?url=$ENC" "$OUT/viewer.png" 120 \
  2> "$OUT/browser.log"
"$PY" "$ROOT/scripts/web/palette_check.py" "$OUT/viewer.png" "$K"
