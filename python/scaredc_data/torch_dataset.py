"""`TorchDataset`: the numpy `Dataset` as a `torch.utils.data.Dataset`.

Imported only on first use of `scaredc_data.TorchDataset`; without PyTorch
that raises an ImportError saying how to install it (the numpy `Dataset`
keeps working). Images become C x H x W uint8 tensors, every other array a
tensor of its dtype; strings, ints, floats and None pass through.
"""

try:
    import torch
except ImportError as e:  # pragma: no cover - exercised without torch
    raise ImportError(
        "scaredc_data.TorchDataset needs PyTorch, which is not installed: "
        "pip install torch (or pip install ./python[torch]); "
        "scaredc_data.Dataset reads the release with numpy alone"
    ) from e

import numpy as np

from .dataset import Dataset


class TorchDataset(torch.utils.data.Dataset):
    """`Dataset(root, split)` with tensors; see `scaredc_data.Dataset`."""

    def __init__(self, root, split="train"):
        self.inner = Dataset(root, split)

    def __len__(self):
        return len(self.inner)

    def __getitem__(self, i):
        out = {}
        for k, v in self.inner[i].items():
            if isinstance(v, np.ndarray):
                t = torch.from_numpy(np.ascontiguousarray(v))
                out[k] = t.permute(2, 0, 1) if k in ("left", "right") else t
            else:
                out[k] = v
        return out
