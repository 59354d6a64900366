#!/usr/bin/env python3
"""OpenCV reference for scaredc's rectification tests (src/domain/stereo/rectify.rs).

Usage: rectify_reference.py REQUEST.json  (prints the answer as JSON on stdout)

REQUEST: {"cases": [{"name", "K1", "D1", "K2", "D2", "R", "T", "size": [w, h],
                     "alpha": float (-1 = OpenCV default), "zero_disparity": bool,
                     "new_size": [w, h] ([0, 0] = same as size)}],
          "remap": [{"case": name, "input": png, "camera": 1 | 2,
                     "output": png, "map_out": raw float32 (x, y interleaved)}]}
ANSWER:  {"opencv": version, "cases": {name: {"R1", "R2", "P1", "P2", "Q",
                                              "roi1", "roi2"}}}

Exits non-zero (never silently) when cv2 or numpy is missing: the Rust test
must fail, not skip, without OpenCV.
"""
import json
import sys

import cv2
import numpy as np


def rectify(case):
    k1, d1 = np.array(case["K1"], float), np.array(case["D1"], float)
    k2, d2 = np.array(case["K2"], float), np.array(case["D2"], float)
    r, t = np.array(case["R"], float), np.array(case["T"], float).reshape(3, 1)
    flags = cv2.CALIB_ZERO_DISPARITY if case["zero_disparity"] else 0
    r1, r2, p1, p2, q, roi1, roi2 = cv2.stereoRectify(
        k1, d1, k2, d2, tuple(case["size"]), r, t,
        flags=flags, alpha=case["alpha"], newImageSize=tuple(case["new_size"]))
    return {"R1": r1.tolist(), "R2": r2.tolist(), "P1": p1.tolist(), "P2": p2.tolist(),
            "Q": q.tolist(), "roi1": list(roi1), "roi2": list(roi2)}


def main():
    with open(sys.argv[1]) as f:
        req = json.load(f)
    cases = {c["name"]: c for c in req["cases"]}
    out = {name: rectify(c) for name, c in cases.items()}
    for job in req.get("remap", []):
        case, res = cases[job["case"]], out[job["case"]]
        cam = job["camera"]
        k, d = np.array(case[f"K{cam}"], float), np.array(case[f"D{cam}"], float)
        size = tuple(case["new_size"]) if case["new_size"][0] > 0 else tuple(case["size"])
        mx, my = cv2.initUndistortRectifyMap(k, d, np.array(res[f"R{cam}"]), np.array(res[f"P{cam}"]),
                                             size, cv2.CV_32FC1)
        img = cv2.imread(job["input"], cv2.IMREAD_UNCHANGED)
        if img is None:
            sys.exit(f"cannot read {job['input']}")
        rect = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        if not cv2.imwrite(job["output"], rect):
            sys.exit(f"cannot write {job['output']}")
        np.dstack([mx, my]).astype("<f4").tofile(job["map_out"])
    json.dump({"opencv": cv2.__version__, "cases": out}, sys.stdout)


if __name__ == "__main__":
    main()
