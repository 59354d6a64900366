#!/usr/bin/env bash
# setup.sh - install the real external components scaredc drives: COLMAP and ffmpeg (Debian),
# and for the test suite OpenCV's Python bindings (the rectification reference). Idempotent and
# quick when everything is present. SLURM is installed and started by start-slurm.sh.
set -euo pipefail
log() { echo "[setup] $*" >&2; }

need=()
command -v colmap >/dev/null 2>&1 || need+=(colmap)
command -v ffmpeg >/dev/null 2>&1 || need+=(ffmpeg)
command -v ffprobe >/dev/null 2>&1 || need+=(ffmpeg)
if [[ ${#need[@]} -gt 0 ]]; then
  log "installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get -o DPkg::Lock::Timeout=600 update -qq
  apt-get -o DPkg::Lock::Timeout=600 install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi

if [[ ${SCAREDC_SETUP_PYTHON:-1} == 1 ]] && ! python3 -c 'import cv2, numpy' >/dev/null 2>&1; then
  log "installing opencv-python-headless and numpy (pip)"
  python3 -m pip install -q opencv-python-headless numpy
fi
log "colmap: $(colmap -h 2>&1 | head -1)"
log "ffmpeg: $(ffmpeg -version 2>&1 | head -1)"
