"""The numpy `Dataset` over one split of a SCARED-C release.

A release (the out tree of `scaredc run`) lists its frames in
`splits/train.csv` and `splits/val.csv` (header `sequence,frame,left,right,
depth,disparity,mask,rectification,image,release_depth,scene_points,
frame_data,intrinsics,label_score_corrected,label_score_original,kind,
image_right`; paths relative to the release root; a path the release does
not publish is empty). `kind` is `keyframe` for a sequence's
keyframe (SCARED's structured-light pair, below `SEQ/keyframe/`, frame 0,
no `frame_data`: its pose is the identity) and `video` for a video frame;
a release from before the column has video rows only. Conventions
(docs/GUIDE.md): pixels in
OpenCV's convention (the centre of the top-left pixel is (0, 0)); all
stereo rasters on the rectified left grid; disparity `d = x_left - x_right`
> 0 in pixels, depth Z along the rectified left axis in mm, `Z = f B / d`
with the rectified focal length `P1[0,0]` and baseline `-P2[0,3]/P2[0,0]`;
0 = invalid in disparity and depth, the mask 255 = valid.

A compact release (scaredc's default) has no rectified pair and no stereo
depth for its video frames: the loader makes them (`derive.py`: OpenCV's
remap of `image`/`image_right` with `rectification.yaml`, `Z = f B / d`).
"""

import csv
import json
import os
import re

import numpy as np
import tifffile
from PIL import Image

from .derive import depth_from_disparity, read_storage_text, rectify_pair, storage_matrices

_SCALAR = re.compile(r"^(\w+):\s*([-+0-9.eE]+|\.?[Nn]a[Nn]|[-+]?\.[Ii]nf)\s*$", re.MULTILINE)


def read_rectification(path):
    """`rectification.yaml` (OpenCV FileStorage) as a dict: `R1`, `R2`,
    `P1`, `P2`, `Q` (float64 arrays), `image_width`, `image_height`,
    `focal_px`, `baseline_mm`."""
    text = read_storage_text(path)
    out = storage_matrices(text)
    for name, value in _SCALAR.findall(text):
        out[name] = float(value)
    missing = [k for k in ("R1", "R2", "P1", "P2", "Q", "image_width", "image_height") if k not in out]
    if missing:
        raise ValueError(f"{path}: not a scaredc rectification.yaml (missing {', '.join(missing)})")
    out["image_width"] = int(out["image_width"])
    out["image_height"] = int(out["image_height"])
    return out


def read_frame_pose(path):
    """`frame_from_kf` (4x4 float64, mm) of a release `frame_data%06d.json`:
    its `camera-pose`, the corrected pose, taking keyframe-camera points to
    this frame's (unrectified) left camera points."""
    with open(path, encoding="utf-8") as f:
        pose = np.array(json.load(f)["camera-pose"], dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"{path}: camera-pose is {pose.shape}, expected 4x4")
    return pose


def _score(text):
    return float(text) if text else None


KINDS = ("keyframe", "video")


def _kind(row):
    """A row's kind; a CSV without the column holds video frames only."""
    return row.get("kind") or "video"


class Dataset:
    """The frames of one split of a release, in the CSV's order.

    `ds[i]` is a dict: `sequence` (`dataset_N/keyframe_M`), `frame` (int,
    0-based), `left`, `right` (H x W x 3 uint8, rectified), `disparity`,
    `depth` (H x W float32, rectified left grid, 0 = invalid), `mask`
    (H x W bool), `K` (3 x 3, the rectified left camera), `focal_px`,
    `baseline_mm`, `pose` (4 x 4 `rect_from_kf`: keyframe-camera points to
    this frame's rectified left camera, mm, so `depth`, `K` and `pose`
    agree), `frame_from_kf` (the release's pose, unrectified left camera),
    `R1`, `label_score_corrected`, `label_score_original` (float or None),
    `kind` (`"keyframe"` or `"video"`). A keyframe's `frame_from_kf` is the
    identity (it is the keyframe) and its scores are None.

    `kinds` keeps only rows of those kinds (default: both), e.g.
    `Dataset(root, "val", kinds=("keyframe",))` for the structured-light
    pairs alone.
    """

    def __init__(self, root, split="train", kinds=KINDS):
        self.root = os.fspath(root)
        path = os.path.join(self.root, "splits", f"{split}.csv")
        if not os.path.isfile(path):
            raise FileNotFoundError(
                f"{path}: no such split (a release has splits/train.csv and splits/val.csv)"
            )
        unknown = [k for k in kinds if k not in KINDS]
        if unknown or isinstance(kinds, str):
            raise ValueError(f"kinds must be a tuple of {KINDS}, got {kinds!r}")
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        for row in rows:
            if _kind(row) not in KINDS:
                raise ValueError(
                    f"{path}: frame {row.get('sequence')} {row.get('frame')} has kind "
                    f"{row.get('kind')!r} (expected one of {KINDS})"
                )
        self.rows = [r for r in rows if _kind(r) in kinds]
        for row in self.rows:
            if not row.get("left") and not row.get("image_right"):
                raise ValueError(
                    f"{path}: frame {row.get('sequence')} {row.get('frame')} has no stereo "
                    "release (add a `stereo` stage to the pipeline's split `after`)"
                )
        self._rect = {}

    def __len__(self):
        return len(self.rows)

    def _path(self, rel):
        return os.path.join(self.root, rel)

    def rectification(self, rel):
        """The parsed `rectification.yaml` at release-relative `rel` (cached)."""
        if rel not in self._rect:
            self._rect[rel] = read_rectification(self._path(rel))
        return self._rect[rel]

    def __getitem__(self, i):
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} of a split of {len(self)}")
        row = self.rows[i]
        rect = self.rectification(row["rectification"])
        kind = _kind(row)
        if kind == "keyframe" and not row.get("frame_data"):
            frame_from_kf = np.eye(4)
        else:
            frame_from_kf = read_frame_pose(self._path(row["frame_data"]))
        rect_from_left = np.eye(4)
        rect_from_left[:3, :3] = rect["R1"]
        disparity = tifffile.imread(self._path(row["disparity"]))
        left, right = self._pair(row, rect)
        depth = (
            tifffile.imread(self._path(row["depth"]))
            if row.get("depth")
            else depth_from_disparity(disparity, rect)
        )
        return {
            "sequence": row["sequence"],
            "frame": int(row["frame"]),
            "left": left,
            "right": right,
            "disparity": disparity,
            "depth": depth,
            "mask": np.asarray(Image.open(self._path(row["mask"]))) > 0,
            "K": rect["P1"][:, :3].copy(),
            "focal_px": float(rect["P1"][0, 0]),
            "baseline_mm": float(-rect["P2"][0, 3] / rect["P2"][0, 0]),
            "pose": rect_from_left @ frame_from_kf,
            "frame_from_kf": frame_from_kf,
            "R1": rect["R1"].copy(),
            "label_score_corrected": _score(row.get("label_score_corrected")),
            "label_score_original": _score(row.get("label_score_original")),
            "kind": kind,
        }

    def _pair(self, row, rect):
        """The rectified pair: the release's files, or (a compact release)
        the unrectified video frames rectified here."""
        rgb = lambda rel: np.asarray(Image.open(self._path(rel)).convert("RGB"))
        if row.get("left"):
            return rgb(row["left"]), rgb(row["right"])
        return rectify_pair(rgb(row["image"]), rgb(row["image_right"]), rect)

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]
