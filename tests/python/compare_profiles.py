"""Checks that a compact release loses nothing: what it leaves out, made as
the loader makes it (`python/scaredc_data/derive.py`), equals the full
release's file.

Usage: compare_profiles.py COMPACT_ROOT FULL_ROOT SEQUENCE FRAME [FRAME ...]

Per frame:
- the compact release has no `scene_points/`, `original/`, stereo `depth/`,
  `left/` or `right/` file, and the full one has each;
- the files both publish (depth EXR, disparity, mask, image) are the same bytes;
- `scene_points_from_depth` of the depth EXR equals the full scene points
  bit for bit (float32 patterns, zeros included);
- `depth_from_disparity` is within 1e-6 (relative) of the full stereo depth,
  0 exactly where it is 0;
- `rectify_pair` (OpenCV's remap) of the video frames is within a grey
  level of scaredc's rectified pair on average (figures printed).
Prints the figures; exits 1 on a failed check.
"""

import os
import sys

import cv2
import numpy as np
import tifffile

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "python"))
from scaredc_data import (  # noqa: E402
    depth_from_disparity,
    read_camera_matrix,
    read_rectification,
    rectify_pair,
    scene_points_from_depth,
)


def check(cond, what):
    if not cond:
        print("FAIL", what)
        sys.exit(1)


def same_bytes(a, b):
    with open(a, "rb") as fa, open(b, "rb") as fb:
        return fa.read() == fb.read()


def main():
    compact, full, seq, frames = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
    c, f = os.path.join(compact, seq), os.path.join(full, seq)
    k = read_camera_matrix(os.path.join(c, "intrinsics.yaml"))
    rect = read_rectification(os.path.join(c, "stereo", "rectification.yaml"))
    rgb = lambda p: cv2.cvtColor(cv2.imread(p), cv2.COLOR_BGR2RGB)
    diffs = []
    for fr in frames:
        n = f"{int(fr):06d}"
        dropped = [
            f"scene_points/scene_points{n}.tiff",
            f"original/scene_points/scene_points{n}.tiff",
            f"stereo/depth/depth{n}.tiff",
            f"stereo/left/frame{n}.png",
            f"stereo/right/frame{n}.png",
        ]
        for rel in dropped:
            check(not os.path.exists(os.path.join(c, rel)), f"compact has no {rel}")
            check(os.path.exists(os.path.join(f, rel)), f"full has {rel}")
        kept = [
            f"depth/depth{n}.exr",
            f"stereo/disparity/disparity{n}.tiff",
            f"stereo/mask/mask{n}.png",
            f"rgb_frames/frame{n}.png",
            f"frame_data/frame_data{n}.json",
        ]
        for rel in kept:
            check(same_bytes(os.path.join(c, rel), os.path.join(f, rel)), f"{rel}: same bytes")
        z = cv2.imread(os.path.join(c, "depth", f"depth{n}.exr"), cv2.IMREAD_ANYDEPTH)
        xyz = scene_points_from_depth(z, k)
        full_xyz = tifffile.imread(os.path.join(f, "scene_points", f"scene_points{n}.tiff"))
        check(full_xyz.dtype == np.float32 and full_xyz.shape == xyz.shape, "scene point shapes")
        check(
            np.array_equal(xyz.view(np.uint32), full_xyz.view(np.uint32)),
            f"{n}: scene points from depth bit for bit ({np.count_nonzero(xyz != full_xyz)} differ)",
        )
        d = tifffile.imread(os.path.join(c, "stereo", "disparity", f"disparity{n}.tiff"))
        sd = depth_from_disparity(d, rect)
        full_sd = tifffile.imread(os.path.join(f, "stereo", "depth", f"depth{n}.tiff"))
        check(np.array_equal(sd == 0, full_sd == 0), f"{n}: stereo depth invalid where the full one is")
        v = full_sd > 0
        rel = np.abs(sd[v].astype(np.float64) - full_sd[v]) / full_sd[v]
        check(rel.max() < 1e-6, f"{n}: f B / d vs the full stereo depth, max rel {rel.max():.1e}")
        left, right = rectify_pair(
            rgb(os.path.join(c, "rgb_frames", f"frame{n}.png")),
            rgb(os.path.join(c, "frames", "right", f"{n}.png")),
            rect,
        )
        for mine, name in ((left, "left"), (right, "right")):
            theirs = rgb(os.path.join(f, "stereo", name, f"frame{n}.png"))
            diff = np.abs(mine.astype(np.int16) - theirs.astype(np.int16))
            diffs.append((n, name, diff.mean(), np.percentile(diff, 99), diff.max()))
            check(diff.mean() < 1.0, f"{n} {name}: remap mean |diff| {diff.mean():.3f}")
        print(f"frame {n}: scene points bit for bit, stereo depth max rel {rel.max():.1e}, "
              f"remap mean |diff| {diffs[-2][2]:.3f}/{diffs[-1][2]:.3f}, "
              f"p99 {diffs[-2][3]:.0f}/{diffs[-1][3]:.0f}, max {diffs[-2][4]}/{diffs[-1][4]}")
    print("ok")


main()
