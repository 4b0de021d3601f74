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
rm -f "$OUT/empty.png" "$OUT/viewer.png"
trap 'kill "$viewer" "${browser:-}" 2>/dev/null || true; rm -rf "$work"' EXIT
"$RERUN" --serve-web --bind 127.0.0.1 --web-viewer-port "$WEB_PORT" --port "$GRPC_PORT" > "$OUT/viewer.log" 2>&1 &
viewer=$!
for _ in $(seq 100); do curl -sf "http://127.0.0.1:$WEB_PORT/" >/dev/null && break; sleep 0.1; done

ENC=$("$PY" -c 'import sys, urllib.parse; print(urllib.parse.quote(sys.argv[1], safe=""))' "rerun+http://127.0.0.1:$GRPC_PORT/proxy")
VIEW="http://127.0.0.1:$WEB_PORT/?url=$ENC"
# One browser on the live view from before the run to its end: the empty view first (the
# control), the final one once the run has ended (it follows the data as it arrives).
PLAYWRIGHT="$WEB/node_modules/playwright-core/index.mjs" \
  node "$ROOT/scripts/web/screenshot.mjs" "$VIEW" "$OUT/empty.png" "$OUT/viewer.png:$work/run-ended" \
  > "$OUT/browser.log" 2>&1 &
browser=$!
# The baseline (the viewer before any data) must be taken before the run starts.
for _ in $(seq 600); do [ -f "$OUT/empty.png" ] && break; sleep 0.2; done
[ -f "$OUT/empty.png" ] || { cat "$OUT/browser.log"; exit 1; }

# Three tasks of the validation sequence, a few demonstrations, a short run: enough for the
# knowledge space to hold several components.
"$STELLAR" export --tasks reach-v3,drawer-close-v3,button-press-v3 --episodes-per-task 20 \
  --no-images --out "$work/data" > "$OUT/export.log"
cat > "$work/run.toml" <<'TOML'
preset = "cw10-cpu"
[train]
steps_per_task = 300
[eval]
episodes_per_task = 2
max_steps = 100
workers = 1
TOML
URL="rerun+http://127.0.0.1:$GRPC_PORT/proxy"
echo "rerun_web_check: training into the live viewer ($VIEW)"
"$STELLAR" run --config "$work/run.toml" --dataset "$work/data" --variants t_stellar --seeds 0 \
  --out "$work/run" --rerun "$URL" > "$OUT/run.log" 2>&1
touch "$work/run-ended"
# Components holding at least 5% of the latents (memoVB's counts N_k, heaviest first).
COMPONENTS=$("$PY" -c '
import json, sys
d = sys.argv[1]; latest = open(d + "/latest").read().strip()
n = json.load(open(d + "/" + latest + "/knowledge.json"))["total"]["n"]["data"]
print(" ".join(str(k) for k, v in enumerate(n) if v >= 0.05 * sum(n)))' "$work/run/checkpoints/t_stellar_seed0")
echo "rerun_web_check: the run ended with components $COMPONENTS holding 5% of the latents or more"
if [ "$(echo $COMPONENTS | wc -w)" -lt 2 ]; then
  echo "rerun_web_check: one colour cannot show components apart; train longer" >&2
  exit 1
fi
wait "$browser" || { cat "$OUT/browser.log"; exit 1; }
"$PY" "$ROOT/scripts/web/palette_check.py" "$OUT/viewer.png" "$OUT/empty.png" $COMPONENTS
