"""Frames per second of `scaredc_data.Dataset` reading a split of a release.

Usage: python3 python/bench_loader.py RELEASE_ROOT [--split train] [--passes 3]

Reads every frame of the split `passes` times (the first pass warms the page
cache; the figure is the best later pass) and prints frames/s and MB/s of
release files read. Run it with the package importable (`pip install
./python`, or PYTHONPATH=python).
"""

import argparse
import os
import time

from scaredc_data import Dataset

ap = argparse.ArgumentParser()
ap.add_argument("root")
ap.add_argument("--split", default="train")
ap.add_argument("--passes", type=int, default=3)
a = ap.parse_args()
ds = Dataset(a.root, a.split)
if len(ds) == 0:
    raise SystemExit(f"{a.root}: split {a.split} is empty")
cols = ("left", "right", "depth", "disparity", "mask", "frame_data")
size = sum(os.path.getsize(os.path.join(a.root, r[c])) for r in ds.rows for c in cols)
h, w = ds[0]["disparity"].shape
best = None
for p in range(max(a.passes, 2)):
    t0 = time.perf_counter()
    for s in ds:
        pass
    dt = time.perf_counter() - t0
    if p > 0:
        best = dt if best is None else min(best, dt)
print(f"{len(ds)} frames of {w}x{h} ({a.split}): {len(ds) / best:.1f} frames/s, "
      f"{size / best / 1e6:.1f} MB/s, {size / len(ds) / 1e6:.3f} MB per frame")
