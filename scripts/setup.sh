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

# OpenCV is pinned: the rectification test compares remapped images with
# OpenCV's to 1 grey level, and 4.x's fixed-point remap differs by 2 at
# 130,000 pixels of the fixture (5.1 differs by 1 at one pixel).
OPENCV=5.1.0.95
if [[ ${SCAREDC_SETUP_PYTHON:-1} == 1 ]] &&
  ! python3 -c "import cv2, numpy, sys; sys.exit(cv2.__version__ != '${OPENCV%.*}')" >/dev/null 2>&1; then
  log "installing opencv-python-headless==$OPENCV and numpy (pip)"
  python3 -m pip install -q "opencv-python-headless==$OPENCV" numpy
fi
log "colmap: $(colmap -h 2>&1 | head -1)"
log "ffmpeg: $(ffmpeg -version 2>&1 | head -1)"
