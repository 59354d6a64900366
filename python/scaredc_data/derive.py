"""What a compact release leaves out, made from what it keeps.

A compact release (scaredc's default `profile`) publishes no file that is
another form of a published one. The formulas, in the conventions of
docs/GUIDE.md (pixel centres at integer coordinates, the top-left one at
(0, 0); millimetres; 0 = invalid):

- `scene_points_from_depth(depth, K)`: a frame's scene points (what
  `scene_points/scene_points%06d.tiff` of a full release holds), bit for bit:
  `X = (u - cx) * f32(1/fx) * Z`, `Y = (v - cy) * f32(1/fy) * Z` in float32,
  `K` from the sequence's `intrinsics.yaml` (`read_camera_matrix`).
- `depth_from_disparity(disparity, rect)`: the stereo release's depth,
  `Z = f * B / d` with `f = P1[0,0]`, `B = -P2[0,3] / P2[0,0]` from
  `rectification.yaml` (within float32 rounding of the full release's file).
- `rectify_pair(left, right, rect)`: the rectified pair, OpenCV's
  `initUndistortRectifyMap(M1, D1, R1, P1)` and `remap` (bilinear) of the
  unrectified video frames (`image`, `image_right` in the split CSVs);
  within a grey level or two of scaredc's own remap. Needs `cv2`.
"""

import re

import numpy as np

_MATRIX = re.compile(
    r"^(\w+):\s*!!opencv-matrix\s+rows:\s*(\d+)\s+cols:\s*(\d+)\s+dt:\s*\w\s+data:\s*\[([^\]]*)\]",
    re.MULTILINE,
)


def read_storage_text(path):
    """An OpenCV FileStorage YAML file's text without its comment lines."""
    with open(path, encoding="utf-8") as f:
        return "\n".join(l for l in f.read().splitlines() if not l.lstrip().startswith("#"))


def storage_matrices(text):
    """Every `!!opencv-matrix` of a FileStorage text, by name (float64 arrays)."""
    out = {}
    for name, rows, cols, data in _MATRIX.findall(text):
        values = np.array([float(v) for v in data.replace("\n", " ").split(",")], dtype=np.float64)
        out[name] = values.reshape(int(rows), int(cols))
    return out


def read_camera_matrix(path):
    """`camera_matrix` (3 x 3 float64) of a release `intrinsics.yaml`."""
    matrices = storage_matrices(read_storage_text(path))
    if "camera_matrix" not in matrices:
        raise ValueError(f"{path}: no camera_matrix (not a scaredc intrinsics.yaml)")
    return matrices["camera_matrix"]


def scene_points_from_depth(depth, K):
    """H x W x 3 float32 scene points of an H x W float32 depth map (mm)."""
    depth = np.asarray(depth, dtype=np.float32)
    h, w = depth.shape
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    # The same float32 operations, in the same order, as scaredc's reprojector.
    ray_x = (np.arange(w, dtype=np.float32) - np.float32(cx)) * np.float32(1.0 / fx)
    ray_y = (np.arange(h, dtype=np.float32) - np.float32(cy)) * np.float32(1.0 / fy)
    valid = np.isfinite(depth) & (depth > 0)
    out = np.zeros((h, w, 3), dtype=np.float32)
    out[..., 0] = np.where(valid, ray_x[None, :] * depth, np.float32(0))
    out[..., 1] = np.where(valid, ray_y[:, None] * depth, np.float32(0))
    out[..., 2] = np.where(valid, depth, np.float32(0))
    return out


def depth_from_disparity(disparity, rect):
    """H x W float32 depth (mm, rectified left camera) of a disparity map."""
    d = np.asarray(disparity, dtype=np.float64)
    f = rect["P1"][0, 0]
    b = -rect["P2"][0, 3] / rect["P2"][0, 0]
    with np.errstate(divide="ignore"):
        z = np.where(d > 0, f * b / np.where(d > 0, d, 1.0), 0.0)
    return z.astype(np.float32)


def rectify_pair(left, right, rect):
    """The rectified (left, right) H x W x 3 uint8 images of an unrectified pair."""
    try:
        import cv2
    except ImportError as e:  # pragma: no cover - the message is the point
        raise ImportError(
            "a compact release's rectified pair is made with OpenCV: pip install opencv-python"
        ) from e
    missing = [k for k in ("M1", "D1", "M2", "D2") if k not in rect]
    if missing:
        raise ValueError(
            f"rectification.yaml lacks {', '.join(missing)} (written by scaredc before compact "
            "releases): rebuild the release, or read a full one"
        )
    size = (rect["image_width"], rect["image_height"])
    out = []
    for img, m, d, r, p in (
        (left, rect["M1"], rect["D1"], rect["R1"], rect["P1"]),
        (right, rect["M2"], rect["D2"], rect["R2"], rect["P2"]),
    ):
        mx, my = cv2.initUndistortRectifyMap(m, d, r, p, size, cv2.CV_32FC1)
        out.append(cv2.remap(np.ascontiguousarray(img), mx, my, cv2.INTER_LINEAR))
    return out[0], out[1]
