"""Reads a `scaredc export --format monodepth` tree exactly as the SCARED
loaders of AF-SfMLearner / EndoDAC / Monodepth2-derived code do
(`SCAREDRAWDataset.get_image_path`: `image_0{2,3}/data/{:010d}.png`;
`get_depth`: `scene_points{:06d}.tiff` of `frame_index - 1`, read with
`cv2.imread(path, 3)[:, :, 0][0:1024, :]`; `export_gt_depth.py` and
`evaluate_depth.py`: `test_files.txt` with `gt_depths.npz["data"]` in its
order), and compares what they get with the release it came from.

Usage: read_monodepth.py EXPORT RELEASE SPLIT_NAME LABELS(corrected|original)

Checks, for every line of train_files.txt, val_files.txt and
test_files.txt: the image (and, for train and val, the neighbours n - 1
and n + 1) exists; the depth the loader reads equals the release's label
(`depth/depth%06d.exr` of frame n - 1, or `original/depth/`; the keyframe's
`keyframe/depth.exr` for n = 0) exactly, float32 for float32; channels X
and Y follow the pinhole of `intrinsics.yaml`; the left image is the
release's pixel for pixel; gt_depths.npz row i is test line i's depth.
Prints counts and `ok`; exits 1 on a mismatch, 3 if a package is missing.
"""

import os
import sys

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")  # before cv2 is imported

try:
    import cv2
    import numpy as np
except ImportError as e:
    print(f"missing python package: {e.name} (run scripts/setup.sh)", file=sys.stderr)
    sys.exit(3)

export, release, split_name, labels = sys.argv[1:5]
side_map = {"2": 2, "3": 3, "l": 2, "r": 3}


def readlines(path):
    with open(path) as f:
        return f.read().splitlines()


def get_image_path(folder, frame_index, side):
    f_str = "{:010d}{}".format(frame_index, ".png")
    return os.path.join(export, folder, "image_0{}/data".format(side_map[side]), f_str)


def get_depth(folder, frame_index, side):
    f_str = "scene_points{:06d}.tiff".format(frame_index - 1)
    depth_path = os.path.join(export, folder, "image_0{}/data/groundtruth".format(side_map[side]), f_str)
    depth_gt = cv2.imread(depth_path, 3)
    assert depth_gt is not None, depth_path
    depth_gt = depth_gt[:, :, 0]
    return depth_gt[0:1024, :]


def release_dir(folder):
    d, k = folder.split("/")
    return os.path.join(release, "dataset_" + d[len("dataset"):], "keyframe_" + k[len("keyframe"):])


def release_label(folder, n):
    seq = release_dir(folder)
    if n == 0:
        path = os.path.join(seq, "keyframe", "depth.exr")
    elif labels == "original":
        path = os.path.join(seq, "original", "depth", "depth{:06d}.exr".format(n - 1))
    else:
        path = os.path.join(seq, "depth", "depth{:06d}.exr".format(n - 1))
    z = cv2.imread(path, cv2.IMREAD_ANYDEPTH)
    assert z is not None and z.dtype == np.float32, path
    return z


def release_image(folder, n):
    seq = release_dir(folder)
    if n == 0:
        return os.path.join(seq, "keyframe", "left.png")
    return os.path.join(seq, "rgb_frames", "frame{:06d}.png".format(n - 1))


def intrinsics(folder, n):
    seq = release_dir(folder)
    path = os.path.join(seq, "keyframe", "intrinsics.yaml") if n == 0 else os.path.join(seq, "intrinsics.yaml")
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    return fs.getNode("camera_matrix").mat()


splits = os.path.join(export, "splits", split_name)
checked = 0
depths = {}
for name in ("train", "val", "test"):
    lines = readlines(os.path.join(splits, name + "_files.txt"))
    for line in lines:
        folder, frame_index, side = line.split()
        frame_index = int(frame_index)
        assert side == "l", line
        ids = [0, -1, 1] if name != "test" else [0]
        for i in ids:
            p = get_image_path(folder, frame_index + i, side)
            assert os.path.isfile(p), f"{name}: {line}: {p} is missing"
        left = cv2.imread(get_image_path(folder, frame_index, side))
        assert np.array_equal(left, cv2.imread(release_image(folder, frame_index))), line
        depth = get_depth(folder, frame_index, side)
        want = release_label(folder, frame_index)[0:1024, :]
        assert depth.dtype == np.float32 and depth.shape == want.shape, (line, depth.shape, want.shape)
        assert np.array_equal(depth, want), f"{line}: depth differs from the release's label by {np.abs(depth - want).max()}"
        assert (depth > 0).sum() > 0.2 * depth.size, f"{line}: only {(depth > 0).mean():.2f} of the label is valid"
        xyz = cv2.imread(os.path.join(export, folder, "image_02/data/groundtruth", "scene_points{:06d}.tiff".format(frame_index - 1)), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
        k = intrinsics(folder, frame_index)
        v, u = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]]
        if frame_index > 0:
            x = (u - k[0, 2]) * want / k[0, 0]
            y = (v - k[1, 2]) * want / k[1, 1]
            assert np.allclose(xyz[:, :, 0], x, rtol=1e-5, atol=1e-4), line
            assert np.allclose(xyz[:, :, 1], y, rtol=1e-5, atol=1e-4), line
        else:
            assert not xyz[:, :, :2].any(), "a keyframe's X and Y are 0"
        if name == "test":
            depths.setdefault("test", []).append(depth)
        checked += 1
    print(f"{name}: {len(lines)} lines")

gt = np.load(os.path.join(splits, "gt_depths.npz"), fix_imports=True, encoding="latin1", allow_pickle=True)["data"]
test = depths.get("test", [])
assert len(gt) == len(test), (len(gt), len(test))
for i, d in enumerate(test):
    assert np.array_equal(gt[i], d), f"gt_depths.npz row {i} differs from test line {i}'s depth"
print(f"gt_depths: {gt.shape} {gt.dtype}")
print(f"checked {checked} lines")
print("ok")
