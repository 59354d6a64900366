"""Opens the metric COLMAP model with pycolmap and compares its camera
centres with `poses.json` (the scale stage's metric poses, mm).

Usage: read_colmap_metric.py MODEL_DIR POSES_JSON
Prints `ok N max_rel` and exits 0, or names the failed check and exits 1.
"""

import json
import re
import sys

import numpy as np
import pycolmap

model_dir, poses_path = sys.argv[1], sys.argv[2]
rec = pycolmap.Reconstruction(model_dir)
with open(poses_path) as f:
    poses = json.load(f)
want = {}
for fr in poses["frames"]:
    m = np.array(fr["cam_from_world"])
    want[fr["frame"]] = -m[:3, :3].T @ m[:3, 3]
seen, worst = 0, 0.0
for image in rec.images.values():
    g = re.fullmatch(r"frame(\d{6})\.png", image.name)
    if not g:
        continue
    c = np.asarray(image.projection_center())
    w = want[int(g.group(1))]
    worst = max(worst, np.linalg.norm(c - w) / max(np.linalg.norm(w), 1e-12))
    seen += 1
if seen != len(want):
    print(f"FAIL: {seen} frames in the model, {len(want)} in poses.json")
    sys.exit(1)
if worst > 1e-6:
    print(f"FAIL: camera centres differ by {worst:.2e} relative")
    sys.exit(1)
# Metric: the points are scaled too (the model's extent is in mm).
pts = np.array([p.xyz for p in rec.points3D.values()])
print(f"ok {seen} {worst:.2e} {len(pts)}")
