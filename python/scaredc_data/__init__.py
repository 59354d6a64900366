"""Read a SCARED-C release built by scaredc.

`Dataset(root, split)` (numpy only) reads `root/splits/<split>.csv` and
gives per frame the rectified stereo pair, its float disparity and depth,
the validity mask, the rectified camera, the pose and the label scores.
`TorchDataset` wraps it for PyTorch; it is imported only when first used,
so this package never needs torch otherwise. `derive` makes what a compact
release leaves out: scene points from depth, stereo depth from disparity,
the rectified pair from the video frames.
"""

from .dataset import Dataset, read_frame_pose, read_rectification
from .derive import depth_from_disparity, read_camera_matrix, rectify_pair, scene_points_from_depth

__all__ = [
    "Dataset",
    "TorchDataset",
    "depth_from_disparity",
    "read_camera_matrix",
    "read_frame_pose",
    "read_rectification",
    "rectify_pair",
    "scene_points_from_depth",
]
__version__ = "0.1.0"


def __getattr__(name):
    # PEP 562: `scaredc_data.TorchDataset` imports torch only when asked for.
    if name == "TorchDataset":
        from .torch_dataset import TorchDataset

        return TorchDataset
    raise AttributeError(f"module 'scaredc_data' has no attribute {name!r}")
