#!/usr/bin/env bash
# Installs what Stellar's video cameras need (Debian packages): FFmpeg's libraries with their
# headers, which stellar-video links through ffmpeg-next (libavcodec-dev, libavformat-dev,
# libavutil-dev, libswscale-dev, found by pkg-config; bindgen reads the headers through
# libclang: clang, libclang-dev), and the ffmpeg CLI, the independent encoder the video tests
# write their H.264 / HEVC / AV1 files with. Debian's libavcodec decodes AV1 through libdav1d
# and encodes it through libsvtav1 (LeRobot's encoder) and libaom-av1.
# Idempotent: a second run finds the packages and returns in about a second.
set -euo pipefail

PACKAGES=(
  ffmpeg
  libavcodec-dev
  libavformat-dev
  libavutil-dev
  libswscale-dev
  clang
  libclang-dev
  pkg-config
)

CACHE="${STELLAR_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/stellar}"
mkdir -p "$CACHE"
# Parallel callers (tests, two bootstraps) wait for one install.
exec 9>"$CACHE/video-env.lock"
flock 9

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "video env: installing ${missing[*]} (Debian)" >&2
  SUDO=""
  if [[ "$(id -u)" != 0 ]]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq >&2
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >&2
fi

# The encoders the writer and the tests use must be in this FFmpeg.
encoders="$(ffmpeg -hide_banner -encoders 2>/dev/null)"
for e in libsvtav1 libx264 libx265; do
  if ! grep -q " $e " <<<"$encoders"; then
    echo "video env: this ffmpeg has no $e encoder" >&2
    exit 1
  fi
done
