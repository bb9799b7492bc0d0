"""Helpers shared by the readers and writers of :mod:`torchhdr.io` (private)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from ..core.errors import DTypeError, ShapeError, StackReadError, ValueRangeError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


def readable_file(path: str | os.PathLike[str], what: str = "image") -> Path:
    """Return ``path`` as a Path after checking that it is an existing, readable regular file."""
    if not isinstance(path, (str, os.PathLike)):
        raise StackReadError(f"expected a file path (str or os.PathLike) for the {what}, got {type(path).__name__}")
    p = Path(path)
    if not p.exists():
        raise StackReadError(f"{p}: cannot read {what}: file not found")
    if p.is_dir():
        raise StackReadError(f"{p}: cannot read {what}: expected a file, got a folder")
    if not os.access(p, os.R_OK):
        raise StackReadError(f"{p}: cannot read {what}: permission denied")
    return p


def sniff(path: Path) -> str | None:
    """Identify a file by its magic bytes: 'PNG', 'JPEG', 'TIFF', 'EXR', 'HDR' or None."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise StackReadError(f"{path}: cannot open file: {exc}") from exc
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return "PNG"
    if head.startswith(b"\xff\xd8"):
        return "JPEG"
    if head[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return "TIFF"
    if head.startswith(b"\x76\x2f\x31\x01"):
        return "EXR"
    if head.startswith(b"#?"):
        return "HDR"
    return None


def image_to_numpy(
    image: object,
    path: Path,
    *,
    channels: tuple[int, ...] | None = (1, 3),
    name: str = "image",
) -> np.ndarray:
    """Validate a ``(C, H, W)`` or ``(1, C, H, W)`` float tensor and return it as a float64 ``(C, H, W)`` array.

    The tensor is detached and copied to the host (writers are the one place where a host copy is the point);
    the input is never modified.
    """
    if not isinstance(image, torch.Tensor):
        raise DTypeError(f"{path}: {name}: expected a torch.Tensor (C, H, W), got {type(image).__name__}")
    if not image.is_floating_point():
        raise DTypeError(
            f"{path}: {name}: expected a floating-point tensor, got dtype {image.dtype}; scale integer images to floats"
        )
    x = image
    if x.dim() == 4:
        if x.shape[0] != 1:
            raise ShapeError(
                f"{path}: {name}: expected (C, H, W) or (1, C, H, W), got shape {tuple(x.shape)} (batch of "
                f"{x.shape[0]}); write one image per file"
            )
        x = x[0]
    if x.dim() != 3:
        raise ShapeError(f"{path}: {name}: expected (C, H, W) or (1, C, H, W), got shape {tuple(image.shape)}")
    if channels is not None and x.shape[0] not in channels:
        allowed = " or ".join(str(c) for c in channels)
        raise ShapeError(f"{path}: {name}: expected C = {allowed} channels, got shape {tuple(image.shape)}")
    if x.shape[1] < 1 or x.shape[2] < 1:
        raise ShapeError(f"{path}: {name}: expected a non-empty image, got shape {tuple(image.shape)}")
    arr = x.detach().to(device="cpu", dtype=torch.float64).numpy()
    return np.array(arr, copy=True)


def reject_nan(arr: np.ndarray, path: Path, name: str = "image", *, inf: bool = False) -> None:
    """Raise ValueRangeError when ``arr`` holds NaN (and Inf when ``inf``)."""
    n_nan = int(np.isnan(arr).sum())
    n_inf = int(np.isinf(arr).sum()) if inf else 0
    if n_nan or n_inf:
        what = f"{n_nan} NaN" + (f" and {n_inf} Inf" if inf else "")
        raise ValueRangeError(f"{path}: {name}: expected finite values, got {what} entries")
