"""The Python loader (`python/scaredc_data`, pip-installed by the Rust test
into a temporary directory) against the files of a release scaredc built.

Usage: test_loader.py RELEASE_ROOT INSTALL_DIR
Every check asserts; prints `ok N` (frames checked) at the end.
"""

import csv
import json
import os
import sys

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")

root, install = sys.argv[1], os.path.realpath(sys.argv[2])

import scaredc_data  # noqa: E402

assert os.path.realpath(scaredc_data.__file__).startswith(install), scaredc_data.__file__
# numpy only: importing the package, and reading, never imports torch.
assert "torch" not in sys.modules
try:
    import torch  # noqa: F401

    have_torch = True
except ImportError:
    have_torch = False
if not have_torch:
    try:
        scaredc_data.TorchDataset
    except ImportError as e:
        assert "needs PyTorch" in str(e) and "pip install torch" in str(e), e
    else:
        raise AssertionError("TorchDataset without torch must raise ImportError")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import tifffile  # noqa: E402

from scaredc_data import Dataset  # noqa: E402

try:
    Dataset(root, "test")
except FileNotFoundError as e:
    assert "splits/test.csv" in str(e), e
else:
    raise AssertionError("a missing split is an error")

try:
    Dataset(root, "train", kinds=("frames",))
except ValueError as e:
    assert "kinds must be" in str(e), e
else:
    raise AssertionError("an unknown kind is an error")

checked = 0
keyframes = 0
for split in ("train", "val"):
    with open(os.path.join(root, "splits", f"{split}.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    ds = Dataset(root, split)
    assert len(ds) == len(rows), (split, len(ds), len(rows))
    with open(os.path.join(root, "splits", f"{split}.txt")) as f:
        plain = [l.split() for l in f.read().splitlines()]
    assert [(r["sequence"], r["frame"]) for r in rows] == [(p[0], p[1]) for p in plain]
    assert [r["image"] for r in rows] == [p[2] for p in plain]
    for kind in ("keyframe", "video"):
        only = Dataset(root, split, kinds=(kind,))
        assert len(only) == sum(r["kind"] == kind for r in rows), (split, kind)
        assert all(only[i]["kind"] == kind for i in range(len(only)))
    for i, s in enumerate(ds):
        row = rows[i]
        seq = s["sequence"]
        assert seq == row["sequence"] and s["frame"] == int(row["frame"])
        assert s["kind"] == row["kind"] and s["kind"] in ("keyframe", "video"), row
        name = f"{s['frame']:06d}"
        if s["kind"] == "keyframe":
            # The keyframe: its own files below SEQ/keyframe/, the identity pose.
            kd = os.path.join(seq, "keyframe")
            assert row["image"] == os.path.join(kd, "left.png"), row
            assert row["release_depth"] == os.path.join(kd, "depth.exr"), row
            assert row["frame_data"] == "" and s["frame"] == 0, row
            assert np.array_equal(s["frame_from_kf"], np.eye(4))
            assert s["label_score_corrected"] is None and s["label_score_original"] is None
            files = {k: os.path.join(root, row[k]) for k in ("left", "right", "disparity", "depth")}
            rect_yaml = os.path.join(root, row["rectification"])
            assert rect_yaml == os.path.join(root, kd, "stereo", "rectification.yaml")
        else:
            sd = os.path.join(root, seq, "stereo")
            files = {
                "left": os.path.join(sd, "left", f"frame{name}.png"),
                "right": os.path.join(sd, "right", f"frame{name}.png"),
                "disparity": os.path.join(sd, "disparity", f"disparity{name}.tiff"),
                "depth": os.path.join(sd, "depth", f"depth{name}.tiff"),
            }
            rect_yaml = os.path.join(sd, "rectification.yaml")
        compact = not os.path.exists(files["left"])
        if compact:
            # A compact release: no rectified pair or stereo depth for video
            # frames (the CSV says so); the loader makes them, as here with
            # cv2 straight from rectification.yaml and the video frames.
            assert s["kind"] == "video" and row["left"] == row["depth"] == "", row
            fs = cv2.FileStorage(rect_yaml, cv2.FILE_STORAGE_READ)
            size = (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))
            for key, raw, cam in (("left", row["image"], "1"), ("right", row["image_right"], "2")):
                m, dist, r, p = (fs.getNode(k + cam).mat() for k in ("M", "D", "R", "P"))
                mx, my = cv2.initUndistortRectifyMap(m, dist, r, p, size, cv2.CV_32FC1)
                img = cv2.imread(os.path.join(root, raw))[:, :, ::-1]
                want = cv2.remap(np.ascontiguousarray(img), mx, my, cv2.INTER_LINEAR)
                assert s[key].dtype == np.uint8 and np.array_equal(s[key], want), key
        else:
            for key in ("left", "right"):
                want = cv2.imread(files[key])[:, :, ::-1]
                assert s[key].dtype == np.uint8 and np.array_equal(s[key], want), key
        d = tifffile.imread(files["disparity"])
        if compact:
            fs = cv2.FileStorage(rect_yaml, cv2.FILE_STORAGE_READ)
            p1, p2 = fs.getNode("P1").mat(), fs.getNode("P2").mat()
            fb = p1[0, 0] * (-p2[0, 3] / p2[0, 0])
            z = np.where(d > 0, fb / np.where(d > 0, d, 1).astype(np.float64), 0).astype(np.float32)
        else:
            z = tifffile.imread(files["depth"])
        assert s["disparity"].dtype == np.float32 and np.array_equal(s["disparity"], d)
        assert np.array_equal(s["depth"], z)
        assert s["mask"].dtype == bool and np.array_equal(s["mask"], d > 0)
        fs = cv2.FileStorage(rect_yaml, cv2.FILE_STORAGE_READ)
        p1, p2, r1 = (fs.getNode(k).mat() for k in ("P1", "P2", "R1"))
        assert np.array_equal(s["K"], p1[:, :3]) and np.array_equal(s["R1"], r1)
        assert s["baseline_mm"] == -p2[0, 3] / p2[0, 0]
        m = s["mask"]
        zz = s["focal_px"] * s["baseline_mm"] / s["disparity"][m]
        assert np.allclose(zz, s["depth"][m], rtol=1e-5)
        if s["kind"] == "keyframe":
            keyframes += 1
            checked += 1
            continue
        # The pose: the release's corrected frame_data, which is poses.json's.
        with open(os.path.join(root, seq, "frame_data", f"frame_data{name}.json")) as f:
            fd = np.array(json.load(f)["camera-pose"])
        assert np.array_equal(s["frame_from_kf"], fd)
        with open(os.path.join(root, seq, "scale", "poses.json")) as f:
            poses = {p["frame"]: np.array(p["frame_from_kf"]) for p in json.load(f)["frames"]}
        assert np.allclose(fd, poses[s["frame"]], atol=1e-6), (fd, poses[s["frame"]])
        rect = np.eye(4)
        rect[:3, :3] = r1
        assert np.allclose(s["pose"], rect @ fd, atol=1e-12)
        # Depth, K and pose agree: a pixel's point, taken to the keyframe and
        # back through the pose, lands on that pixel.
        v, u = np.argwhere(m)[len(np.argwhere(m)) // 2]
        x = np.linalg.inv(s["K"]) @ np.array([u, v, 1.0]) * s["depth"][v, u]
        x_kf = np.linalg.inv(s["pose"]) @ np.append(x, 1.0)
        back = s["K"] @ (s["pose"] @ x_kf)[:3]
        assert np.allclose(back[:2] / back[2], [u, v], atol=1e-6)
        with open(os.path.join(root, seq, "frame_log.json")) as f:
            q = {e["frame"]: e for e in json.load(f).get("label_quality", [])}
        want_q = q.get(s["frame"], {})
        assert s["label_score_corrected"] == want_q.get("corrected"), (s, want_q)
        assert s["label_score_original"] == want_q.get("original")
        checked += 1
assert checked > 0
print("ok", checked, "keyframes", keyframes)
