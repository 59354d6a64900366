#!/usr/bin/env python3
"""OpenCV reference for scaredc's stereo witness (src/domain/witness/).

Usage: witness_reference.py REQUEST.json  (prints the answer as JSON on stdout)

REQUEST: {"K1", "D1", "K2", "D2", "R", "T", "size": [w, h],
          "left": png, "right": png (unrectified, undistorted by nothing),
          "ratio": Lowe's ratio (0.75 if absent)}
ANSWER:  {"opencv": version, "focal_px", "baseline_mm", "matches",
          "median_dy", "median_abs_dy", "median_disparity", "median_depth_mm",
          "points": [[u_left, v_left, disparity, dy], ...] sorted}

What it does is what the issue's reference figure was made with: Bouguet
rectification by cv2.stereoRectify (CALIB_ZERO_DISPARITY, alpha 0),
cv2.initUndistortRectifyMap + cv2.remap (bilinear), SIFT (D. Lowe, IJCV 2004)
on the grey rectified pair, brute-force L2 two-nearest-neighbour matching
with Lowe's ratio test. dy = y_right - y_left and d = x_left - x_right of the
rectified keypoints. No epipolar gate is applied (that would assume the
finding away); matches with d <= 0 are kept in the dy statistics and left
out of the disparity and depth medians, which need a point in front.

Exits non-zero (never silently) when cv2 or numpy is missing: the Rust test
must fail, not skip, without OpenCV.
"""
import json
import sys

import cv2
import numpy as np


def main():
    with open(sys.argv[1]) as f:
        req = json.load(f)
    k1, d1 = np.array(req["K1"], float), np.array(req["D1"], float)
    k2, d2 = np.array(req["K2"], float), np.array(req["D2"], float)
    r, t = np.array(req["R"], float), np.array(req["T"], float).reshape(3, 1)
    size = tuple(req["size"])
    r1, r2, p1, p2, _q, _roi1, _roi2 = cv2.stereoRectify(
        k1, d1, k2, d2, size, r, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    grey = []
    for path, k, d, rr, p in ((req["left"], k1, d1, r1, p1), (req["right"], k2, d2, r2, p2)):
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        if img is None:
            sys.exit(f"cannot read {path}")
        mx, my = cv2.initUndistortRectifyMap(k, d, rr, p, size, cv2.CV_32FC1)
        rect = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        grey.append(cv2.cvtColor(rect, cv2.COLOR_BGR2GRAY))
    sift = cv2.SIFT_create()
    kl, dl = sift.detectAndCompute(grey[0], None)
    kr, dr = sift.detectAndCompute(grey[1], None)
    ratio = req.get("ratio", 0.75)
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(dl, dr, k=2)
    good = [m for m, n in (p for p in pairs if len(p) == 2) if m.distance < ratio * n.distance]
    pl = np.array([kl[m.queryIdx].pt for m in good])
    pr = np.array([kr[m.trainIdx].pt for m in good])
    dy = pr[:, 1] - pl[:, 1]
    disp = pl[:, 0] - pr[:, 0]
    focal, baseline = float(p1[0, 0]), float(-p2[0, 3] / p2[0, 0])
    front = disp > 0
    json.dump({
        "opencv": cv2.__version__,
        "focal_px": focal,
        "baseline_mm": baseline,
        "matches": len(good),
        "median_dy": float(np.median(dy)),
        "median_abs_dy": float(np.median(np.abs(dy))),
        "median_disparity": float(np.median(disp[front])),
        "median_depth_mm": float(np.median(focal * baseline / disp[front])),
        "points": sorted([float(a), float(b), float(c), float(d)]
                         for a, b, c, d in zip(pl[:, 0], pl[:, 1], disp, dy)),
    }, sys.stdout)


if __name__ == "__main__":
    main()
