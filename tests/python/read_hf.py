"""Loads a `scaredc export --format hf` folder with Hugging Face `datasets`,
offline and as it is (`datasets.load_dataset(DIR)`: the dataset card's
`configs` name the WebDataset shards), and compares every value of a few
rows of each split with the release files it came from.

Usage: read_hf.py EXPORT RELEASE CACHE_DIR ROWS_PER_SPLIT [--time]

Per checked row: `left.png` (and `right.png`, when present) pixel for pixel
against the release's PNG; `depth.npy` exactly against the release's
`depth/depth%06d.exr` (the keyframe's `keyframe/depth.exr`); `mask.png` is
255 exactly where the depth is valid; `json`'s K and distortion against
`intrinsics.yaml`, `cam_from_world` and `baseline_mm` against
`frame_data%06d.json` (identity and `keyframe.json` for a keyframe), the
label scores against `splits/*.csv`. With --time, reads every row of the
train split three times more (numpy format) and prints `rows_per_second`.
Prints `ok`; exits 1 on a mismatch, 3 if a package is missing.
"""

import json
import os
import sys
import time

os.environ["HF_DATASETS_OFFLINE"] = "1"  # before datasets is imported
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")

try:
    import cv2
    import datasets
    import numpy as np
except ImportError as e:
    print(f"missing python package: {e.name} (run scripts/setup.sh)", file=sys.stderr)
    sys.exit(3)

export, release, cache_dir, rows = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
timing = "--time" in sys.argv

ds = datasets.load_dataset(export, cache_dir=cache_dir)
print("splits:", {k: len(v) for k, v in ds.items()})
assert set(ds.keys()) >= {"train"}, ds

scores = {}
for name in ("train", "val"):
    with open(os.path.join(release, "splits", name + ".csv")) as f:
        lines = f.read().splitlines()
    header = lines[0].split(",")
    for line in lines[1:]:
        r = dict(zip(header, line.split(",")))
        scores[(r["sequence"], int(r["frame"]), r["kind"])] = r


def score(v):
    return float(v) if v else None


def check(row):
    meta = row["json"]
    seq, frame, kind = meta["sequence"], meta["frame"], meta["kind"]
    base = os.path.join(release, seq)
    csv = scores[(seq, frame, kind)]
    if kind == "keyframe":
        left, right = os.path.join(base, "keyframe/left.png"), os.path.join(base, "keyframe/right.png")
        depth_path, yaml = os.path.join(base, "keyframe/depth.exr"), os.path.join(base, "keyframe/intrinsics.yaml")
    else:
        left = os.path.join(base, "rgb_frames/frame{:06d}.png".format(frame))
        right = os.path.join(base, "frames/right/{:06d}.png".format(frame))
        depth_path, yaml = os.path.join(base, "depth/depth{:06d}.exr".format(frame)), os.path.join(base, "intrinsics.yaml")
    want = cv2.cvtColor(cv2.imread(left), cv2.COLOR_BGR2RGB)
    assert np.array_equal(np.asarray(row["left.png"].convert("RGB")), want), (seq, frame, "left")
    if "right.png" in row:
        want = cv2.cvtColor(cv2.imread(right), cv2.COLOR_BGR2RGB)
        assert np.array_equal(np.asarray(row["right.png"].convert("RGB")), want), (seq, frame, "right")
    z = cv2.imread(depth_path, cv2.IMREAD_ANYDEPTH)
    depth = np.asarray(row["depth.npy"], dtype=np.float32)
    assert depth.shape == z.shape and np.array_equal(depth, z), (seq, frame, "depth")
    mask = np.asarray(row["mask.png"])
    assert np.array_equal(mask == 255, z > 0) and set(np.unique(mask)) <= {0, 255}, (seq, frame, "mask")
    fs = cv2.FileStorage(yaml, cv2.FILE_STORAGE_READ)
    assert np.array_equal(np.array(meta["K"]), fs.getNode("camera_matrix").mat()), (seq, frame, "K")
    assert np.array_equal(np.array(meta["distortion"]), fs.getNode("distortion_coefficients").mat().ravel())
    assert (meta["width"], meta["height"]) == (z.shape[1], z.shape[0])
    if kind == "keyframe":
        assert np.array_equal(np.array(meta["cam_from_world"]), np.eye(4)), (seq, "pose")
        with open(os.path.join(base, "keyframe/keyframe.json")) as f:
            assert meta["baseline_mm"] == json.load(f)["stereo"]["baseline_mm"]
    else:
        with open(os.path.join(base, "frame_data/frame_data{:06d}.json".format(frame))) as f:
            fd = json.load(f)
        assert np.allclose(np.array(meta["cam_from_world"]), np.array(fd["camera-pose"]), rtol=0, atol=1e-9), (seq, frame, "pose")
        t = np.array(fd["camera-calibration"]["T"], dtype=float).ravel()
        assert abs(meta["baseline_mm"] - np.linalg.norm(t)) < 1e-9, (seq, frame, "baseline")
    assert meta["label_score_corrected"] == score(csv["label_score_corrected"]), (seq, frame)
    assert meta["label_score_original"] == score(csv["label_score_original"]), (seq, frame)
    assert row["__key__"] == "{}_{}_{}_{:06d}".format(seq.split("/")[0][8:], seq.split("/")[1][9:], kind, frame)
    return seq, frame, kind


seen = []
for split, d in ds.items():
    n = min(rows, len(d))
    for i in list(range(n)) + [len(d) - 1]:
        seen.append((split,) + check(d[i]))
    print(f"{split}: checked {n + 1} rows of {len(d)}")
print("rows:", json.dumps(sorted(set(seen))))

if timing:
    d = ds["train"].with_format("numpy")
    start = time.perf_counter()
    n = 0
    for _ in range(3):  # three passes: a few rows alone time little
        for row in d:
            n += 1
            assert row["depth.npy"].dtype == np.float32
    dt = time.perf_counter() - start
    print(f"rows_per_second {n / dt:.1f} ({n} rows in {dt:.2f} s)")
print("ok")
