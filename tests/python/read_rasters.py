"""Reads scaredc's release rasters with the readers researchers use and
compares them, bit for bit, with the values scaredc wrote.

Usage: read_rasters.py (exr|xyz) FILE EXPECTED.f32 WIDTH HEIGHT [...]

EXPECTED.f32 holds the written values as little-endian float32, row-major
(H x W for depth, H x W x 3 XYZ for scene points). Depth EXRs are read with
OpenEXR, cv2 (IMREAD_ANYDEPTH) and imageio; scene-point TIFFs with cv2
(IMREAD_UNCHANGED, which returns ZYX: OpenCV's BGR order), imageio and
tifffile. Prints one `ok READER FILE` line per successful read; exits 1 on
a mismatch and 3 if a reader is not installed (never skips one).
"""

import os
import re
import sys

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")  # before cv2 is imported

missing = []
try:
    import numpy as np
except ImportError:
    missing.append("numpy")
for name in ("cv2", "OpenEXR", "imageio", "tifffile"):
    try:
        __import__(name)
    except ImportError:
        missing.append(name)
if missing:
    print(
        "missing python packages: " + ", ".join(missing) + " (run scripts/setup.sh)",
        file=sys.stderr,
    )
    sys.exit(3)

import cv2
import imageio.v3 as iio
import OpenEXR
import tifffile

if re.search(r"OpenEXR:\s+NO", cv2.getBuildInformation()):
    print(
        f"cv2 {cv2.__version__} is built without OpenEXR (opencv-python 5 wheels are); "
        "run scripts/setup.sh, which installs opencv-python-headless<5",
        file=sys.stderr,
    )
    sys.exit(3)

failures = []


def same(reader, path, got, want):
    if got is None:
        failures.append(f"{reader} could not read {path}")
        return
    got = np.asarray(got)
    if got.shape != want.shape or got.dtype != want.dtype:
        failures.append(
            f"{reader} read {path} as {got.dtype} {got.shape}, expected {want.dtype} {want.shape}"
        )
        return
    if not np.array_equal(got.view(np.uint32), want.view(np.uint32)):
        bad = np.argwhere(got.view(np.uint32) != want.view(np.uint32))
        i = tuple(bad[0])
        failures.append(
            f"{reader} read {path}: {len(bad)} values differ, first at {i}: {got[i]} != {want[i]}"
        )
        return
    print(f"ok {reader} {path}")


def exr_channels(path):
    with OpenEXR.File(path) as f:
        return {name: ch.pixels for name, ch in f.channels().items()}


args = sys.argv[1:]
if not args or len(args) % 5:
    print(__doc__, file=sys.stderr)
    sys.exit(2)
for i in range(0, len(args), 5):
    kind, path, raw, w, h = args[i : i + 5]
    w, h = int(w), int(h)
    values = np.fromfile(raw, dtype="<f4").astype(np.float32)
    if kind == "exr":
        want = values.reshape(h, w)
        channels = exr_channels(path)
        if sorted(channels) != ["Y"]:
            failures.append(f"OpenEXR: {path} has channels {sorted(channels)}, expected ['Y']")
        else:
            same("OpenEXR", path, channels["Y"], want)
        same("cv2", path, cv2.imread(path, cv2.IMREAD_ANYDEPTH), want)
        same("imageio", path, iio.imread(path), want)
    elif kind == "xyz":
        want = values.reshape(h, w, 3)
        bgr = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        same("cv2", path, None if bgr is None else bgr[:, :, ::-1].copy(), want)
        same("imageio", path, iio.imread(path), want)
        same("tifffile", path, tifffile.imread(path), want)
    else:
        print(f"unknown kind {kind}", file=sys.stderr)
        sys.exit(2)

for f in failures:
    print(f, file=sys.stderr)
sys.exit(1 if failures else 0)
