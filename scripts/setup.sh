#!/usr/bin/env bash
# setup.sh - install the real external components scaredc drives: COLMAP and ffmpeg (Debian),
# and for the test suite OpenCV's Python bindings with OpenEXR (the rectification reference and a
# release reader), OpenEXR, imageio and tifffile (release readers), pycolmap (the metric COLMAP
# model's reader), wheel (pip-installing the Python loader offline), Chromium with its driver and
# selenium (the report opened in a real browser), roc-validator and rocrate (the release's RO-Crate),
# Hugging Face datasets and pyarrow (the HF export loaded as its users load it). Idempotent and quick when
# everything is present. SLURM is installed and started by start-slurm.sh.
set -euo pipefail
log() { echo "[setup] $*" >&2; }

need=()
command -v colmap >/dev/null 2>&1 || need+=(colmap)
command -v ffmpeg >/dev/null 2>&1 || need+=(ffmpeg)
command -v ffprobe >/dev/null 2>&1 || need+=(ffmpeg)
if [[ ${SCAREDC_SETUP_PYTHON:-1} == 1 ]]; then
  [[ -x /usr/bin/chromium ]] || need+=(chromium)
  [[ -x /usr/bin/chromedriver ]] || need+=(chromium-driver)
fi
if [[ ${#need[@]} -gt 0 ]]; then
  log "installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get -o DPkg::Lock::Timeout=600 update -qq
  apt-get -o DPkg::Lock::Timeout=600 install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi

if [[ ${SCAREDC_SETUP_PYTHON:-1} == 1 ]]; then
  # OpenCV with its OpenEXR codec (the release's depth is EXR): the
  # opencv-python 5 wheels are built without it, the 4.x ones with it. Pinned,
  # so that the rectification test's remap comparison (4.x's fixed-point
  # bilinear remap) sees the same OpenCV in CI as here.
  OPENCV=4.14.0.94
  if ! python3 -c "import re, sys, cv2, numpy; sys.exit(cv2.__version__ != '${OPENCV%.*}' or bool(re.search(r'OpenEXR:\s+NO', cv2.getBuildInformation())))" >/dev/null 2>&1; then
    log "installing opencv-python-headless==$OPENCV (with OpenEXR) and numpy (pip)"
    python3 -m pip install -q "opencv-python-headless==$OPENCV" numpy
  fi
  # The other readers the release is tested with (tests/it/release/readers.rs).
  if ! python3 -c 'import OpenEXR, imageio, tifffile' >/dev/null 2>&1; then
    log "installing OpenEXR, imageio and tifffile (pip)"
    python3 -m pip install -q OpenEXR imageio tifffile
  fi
  # pycolmap opens the release's metric COLMAP model (tests/it/release/formats.rs);
  # pinned: 4.2.1 has Python 3.11 wheels and reads COLMAP 3.x binary models.
  # wheel lets the test `pip install --no-build-isolation ./python` without an index.
  PYCOLMAP=4.2.1
  if ! python3 -c "import sys, pycolmap, wheel, PIL; sys.exit(pycolmap.__version__ != '$PYCOLMAP')" >/dev/null 2>&1; then
    log "installing pycolmap==$PYCOLMAP, wheel and pillow (pip)"
    python3 -m pip install -q "pycolmap==$PYCOLMAP" wheel pillow
  fi
  # The report's browser test (tests/it/release/report.rs) and the RO-Crate's
  # validator and reader, pinned: a validator release can change its checks.
  # (selenium 4.38: later releases need a newer certifi than the index has.)
  SELENIUM=4.38.0 ROC_VALIDATOR=0.13.0 ROCRATE=0.16.0
  if ! python3 -c "import sys, selenium, rocrate_validator, rocrate, importlib.metadata as m; sys.exit(selenium.__version__ != '$SELENIUM' or m.version('roc-validator') != '$ROC_VALIDATOR' or m.version('rocrate') != '$ROCRATE')" >/dev/null 2>&1; then
    log "installing selenium==$SELENIUM roc-validator==$ROC_VALIDATOR rocrate==$ROCRATE (pip)"
    python3 -m pip install -q "selenium==$SELENIUM" "roc-validator==$ROC_VALIDATOR" "rocrate==$ROCRATE"
  fi
  # The HF export is loaded with `datasets` offline (tests/it/release/export.rs);
  # pinned: the WebDataset builder and the card's YAML features are its behaviour.
  DATASETS=5.2.0 PYARROW=26.0.1
  if ! python3 -c "import sys, datasets, pyarrow; sys.exit(datasets.__version__ != '$DATASETS' or pyarrow.__version__ != '$PYARROW')" >/dev/null 2>&1; then
    log "installing datasets==$DATASETS pyarrow==$PYARROW (pip)"
    python3 -m pip install -q "datasets==$DATASETS" "pyarrow==$PYARROW"
  fi
fi
log "colmap: $(colmap -h 2>&1 | head -1)"
log "ffmpeg: $(ffmpeg -version 2>&1 | head -1)"
[[ ! -x /usr/bin/chromium ]] || log "chromium: $(/usr/bin/chromium --version 2>/dev/null | head -1)"
