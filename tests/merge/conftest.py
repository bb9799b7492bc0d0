"""Real-data fixtures of the merge tests: the memorial stack (read directly with OpenCV) and OpenCV's response."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import yaml


@pytest.fixture(scope="module")
def memorial(data_dir):
    """``(bgr_frames uint8 list, times float32 (N,), response_bgr float32 (256, 3))`` of the memorial stack.

    ``response.csv`` is the inverse response OpenCV's MergeDebevec test passes in: 256 rows, ``;``-separated,
    columns in OpenCV's BGR channel order (it was calibrated on BGR images).
    """
    cv2 = pytest.importorskip("cv2")
    folder = data_dir / "stacks" / "memorial"
    csv = data_dir / "reference" / "opencv" / "response.csv"
    if not (folder / "stack.yaml").exists() or not csv.exists():
        pytest.skip(f"memorial stack or OpenCV response missing under {data_dir}")
    meta = yaml.safe_load((folder / "stack.yaml").read_text())
    frames = [cv2.imread(str(folder / name), cv2.IMREAD_UNCHANGED) for name in meta["images"]]
    times = np.asarray(meta["exposure_times"], dtype=np.float32)
    response = np.loadtxt(csv, delimiter=";").astype(np.float32)
    assert response.shape == (256, 3) and all(f is not None and f.dtype == np.uint8 for f in frames)
    return frames, times, response


def to_torch_stack(frames_bgr) -> torch.Tensor:
    """BGR uint8 frames -> RGB float32 stack (1, N, 3, H, W) in [0, 1]."""
    arr = np.stack([f[..., ::-1] for f in frames_bgr])  # (N, H, W, 3) RGB
    return torch.from_numpy(arr).permute(0, 3, 1, 2).contiguous().float().div(255).unsqueeze(0)
