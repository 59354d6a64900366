"""Checks a sequence's stereo release with the readers researchers use.

Usage: read_stereo.py RELEASE_ROOT SEQUENCE FRAME [FRAME ...]

- `rectification.yaml` opens in cv2.FileStorage (R1 R2 P1 P2 Q, size);
- each disparity TIFF reads to the same float32 values in tifffile and cv2;
- depth = f_rect * B / d with the YAML's rectified focal length and
  baseline reproduces the rectified depth TIFF, and, taken back through R1
  into the unrectified camera of `intrinsics.yaml`, the published depth EXR;
- the pair is rectified and the disparity has the right sign: SIFT matches
  between the rectified images lie on one row (median |dy| < 0.5 px) and
  their x_left - x_right agrees with the ground truth at the left feature;
  the right image sampled at x - d matches the left one, at x + d it does not.
A compact release (the default profile) has no rectified pair and no
stereo depth for video frames: they are made as the loader makes them
(`python/scaredc_data/derive.py`, imported from the repository), so the
same checks hold for what a user of a compact release reads.
Prints the figures; exits 1 on a failed check.
"""

import os
import sys

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")  # before cv2 is imported

import cv2
import numpy as np
import tifffile

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "python"))
from scaredc_data import depth_from_disparity, read_rectification, rectify_pair  # noqa: E402


def check(cond, what):
    if not cond:
        print("FAIL", what)
        sys.exit(1)


def main():
    root, seq, frames = sys.argv[1], sys.argv[2], sys.argv[3:]
    sd = os.path.join(root, seq, "stereo")
    fs = cv2.FileStorage(os.path.join(sd, "rectification.yaml"), cv2.FILE_STORAGE_READ)
    check(fs.isOpened(), "cv2 opens rectification.yaml")
    m = {k: fs.getNode(k).mat() for k in ("R1", "R2", "P1", "P2", "Q")}
    w, h = int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real())
    check(m["P1"].shape == (3, 4) and m["Q"].shape == (4, 4), "matrix shapes")
    f = m["P1"][0, 0]
    b = -m["P2"][0, 3] / m["P2"][0, 0]
    check(abs(fs.getNode("focal_px").real() - f) < 1e-9, "focal_px is P1[0,0]")
    check(abs(fs.getNode("baseline_mm").real() - b) < 1e-9, "baseline_mm is -P2[0,3]/P2[0,0]")
    check(m["P1"][0, 2] == m["P2"][0, 2], "zero-disparity rectification")
    fi = cv2.FileStorage(os.path.join(root, seq, "intrinsics.yaml"), cv2.FILE_STORAGE_READ)
    k0 = fi.getNode("camera_matrix").mat()
    k_rect_inv = np.linalg.inv(m["P1"][:, :3])
    sift = cv2.SIFT_create()
    dys, dds = [], []
    for fr in frames:
        name = f"{int(fr):06d}"
        dpath = os.path.join(sd, "disparity", f"disparity{name}.tiff")
        d_tf = tifffile.imread(dpath)
        d_cv = cv2.imread(dpath, cv2.IMREAD_UNCHANGED)
        check(d_tf.dtype == np.float32 and d_tf.shape == (h, w), f"{dpath}: float32 {h}x{w}")
        check(np.array_equal(d_tf, d_cv), f"{dpath}: tifffile and cv2 agree")
        depth_file = os.path.join(sd, "depth", f"depth{name}.tiff")
        if os.path.exists(depth_file):
            depth = tifffile.imread(depth_file)
        else:
            depth = depth_from_disparity(d_tf, read_rectification(os.path.join(sd, "rectification.yaml")))
        mask = cv2.imread(os.path.join(sd, "mask", f"mask{name}.png"), cv2.IMREAD_UNCHANGED) > 0
        check(np.array_equal(mask, d_tf > 0) and np.array_equal(mask, depth > 0), "mask = valid")
        check(mask.mean() > 0.3, f"{name}: coverage {mask.mean():.3f}")
        check((d_tf[mask] > 0).all(), "disparity positive")
        z = f * b / d_tf[mask].astype(np.float64)
        rel = np.abs(z - depth[mask]) / depth[mask]
        check(rel.max() < 1e-5, f"{name}: f B / d vs depth, max rel {rel.max():.2e}")
        # Back into the unrectified camera and onto the published depth.
        v, u = np.nonzero(mask)
        x_rect = (k_rect_inv @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)) * z
        x = m["R1"].T @ x_rect
        p = k0 @ x
        u0, v0 = np.rint(p[0] / p[2]).astype(int), np.rint(p[1] / p[2]).astype(int)
        inside = (u0 >= 0) & (u0 < w) & (v0 >= 0) & (v0 < h)
        published = cv2.imread(
            os.path.join(root, seq, "depth", f"depth{name}.exr"), cv2.IMREAD_ANYDEPTH
        )
        z0 = published[v0[inside], u0[inside]]
        ok = z0 > 0
        rt = np.abs(x[2][inside][ok] - z0[ok]) / z0[ok]
        check(ok.mean() > 0.99, f"{name}: published depth exists where the disparity does")
        check(np.median(rt) < 2e-3 and np.percentile(rt, 95) < 1e-2,
              f"{name}: round trip to the published depth, median rel {np.median(rt):.2e}")
        left_file = os.path.join(sd, "left", f"frame{name}.png")
        if os.path.exists(left_file):
            left = cv2.imread(left_file, cv2.IMREAD_GRAYSCALE)
            right = cv2.imread(os.path.join(sd, "right", f"frame{name}.png"), cv2.IMREAD_GRAYSCALE)
        else:
            raw = lambda p: cv2.cvtColor(cv2.imread(p), cv2.COLOR_BGR2RGB)
            pair = rectify_pair(
                raw(os.path.join(root, seq, "rgb_frames", f"frame{name}.png")),
                raw(os.path.join(root, seq, "frames", "right", f"{name}.png")),
                read_rectification(os.path.join(sd, "rectification.yaml")),
            )
            left, right = (cv2.cvtColor(i, cv2.COLOR_RGB2GRAY) for i in pair)
        check(left.shape == (h, w) and right.shape == (h, w), "image sizes")
        # Photometric: the right image at x - d looks like the left image.
        xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        err = {}
        for sign in (-1, 1):
            warped = cv2.remap(right, xs + sign * d_tf, ys, cv2.INTER_LINEAR)
            err[sign] = np.abs(warped.astype(np.float64) - left)[mask].mean()
        check(err[-1] < 0.5 * err[1], f"{name}: warp error at x-d {err[-1]:.2f}, at x+d {err[1]:.2f}")
        # Features: same row, disparity as labelled.
        kl, dl = sift.detectAndCompute(left, None)
        kr, dr = sift.detectAndCompute(right, None)
        matches = cv2.BFMatcher().knnMatch(dl, dr, k=2)
        for pair in matches:
            if len(pair) == 2 and pair[0].distance < 0.7 * pair[1].distance:
                pl, pr = kl[pair[0].queryIdx].pt, kr[pair[0].trainIdx].pt
                dys.append(pl[1] - pr[1])
                ui, vi = int(round(pl[0])), int(round(pl[1]))
                if mask[vi, ui]:
                    dds.append((pl[0] - pr[0]) - d_tf[vi, ui])
        print(f"frame {name}: coverage {mask.mean():.3f}, f B/d vs depth max rel {rel.max():.1e}, "
              f"vs published median rel {np.median(rt):.1e}, warp error {err[-1]:.2f} (x-d) vs {err[1]:.2f} (x+d)")
    dys, dds = np.abs(np.array(dys)), np.abs(np.array(dds))
    check(len(dys) >= 20 and len(dds) >= 20, f"{len(dys)} matches, {len(dds)} on labels")
    print(f"sift matches {len(dys)}: median |dy| {np.median(dys):.3f} px; "
          f"median |x_l - x_r - d| {np.median(dds):.3f} px on {len(dds)}")
    check(np.median(dys) < 0.5, "matches on one row")
    check(np.median(dds) < 1.0, "matches agree with the disparity")
    print("ok")


main()
