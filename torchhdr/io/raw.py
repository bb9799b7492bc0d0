"""Camera RAW files (DNG, CR2, NEF, ARW, ...) as linear Bayer mosaics, through rawpy (LibRaw).

The mosaic is the sensor's visible area, linearised by LibRaw (linearisation tables applied), with the black
level of each pixel's CFA colour subtracted and divided by ``white - black``: 0 = black level, 1 = saturation.
With ``clip=True`` (default) values are clipped to [0, 1] like any LDR frame of a stack; with ``clip=False``
the noise below the black level stays negative (unbiased for averaging) and nothing above 1 is cut. No
demosaicing, white balance or colour conversion is applied.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..core.errors import StackReadError
from ._common import readable_file

__all__ = ["RawImage", "read_raw"]


@dataclass
class RawImage:
    """A RAW frame as a normalised linear mosaic.

    Attributes:
        path: the file.
        mosaic: ``(1, H, W)`` float32, ``(raw - black[c]) / (white - black[c])`` of the visible area.
        cfa: colours of the visible area's top-left 2x2 block, row-major (``"RGGB"``, ``"BGGR"``, ``"GRBG"``,
            ``"GBRG"``; other strings for non-RGB or X-Trans sensors, whose pattern repeats over 6x6).
        pattern: the ``(2, 2)`` (or larger) CFA colour-index pattern from LibRaw (indices into ``color_desc``).
        color_desc: LibRaw's colour names per index, e.g. ``"RGBG"`` (the second G has its own index).
        black_level: per colour-index black levels (raw units).
        white_level: saturation level (raw units).
        exif: ``ExposureTime`` (s), ``ISO``, ``FNumber``, ``FocalLength`` (mm), ``Timestamp`` (POSIX s) when the
            file records them (non-zero in LibRaw), plus ``CameraWhiteBalance`` / ``DaylightWhiteBalance``.
    """

    path: Path
    mosaic: torch.Tensor
    cfa: str
    pattern: np.ndarray
    color_desc: str
    black_level: list[float]
    white_level: float
    exif: dict[str, Any] = field(default_factory=dict)

    def __repr__(self) -> str:
        _, h, w = self.mosaic.shape
        return (
            f"RawImage(path={str(self.path)!r}, height={h}, width={w}, cfa={self.cfa!r}, black_level={self.black_level}, "
            f"white_level={self.white_level})"
        )


def read_raw(path: str | os.PathLike[str], *, clip: bool = True) -> RawImage:
    """Read a camera RAW file as a linear, black-subtracted, white-normalised Bayer mosaic.

    ``file -> RawImage(mosaic (1, H, W) float32)`` where ``H, W`` are the visible (non-masked) sensor area.

    Args:
        path: the RAW file (any format LibRaw reads: DNG, CR2, CR3, NEF, ARW, RAF, ORF, RW2, ...).
        clip: clip the normalised values to [0, 1].

    Returns:
        :class:`RawImage`.

    Raises:
        StackReadError: missing file, not a RAW file LibRaw can read, a corrupt file, or a white level not above
            the black level.

    References:
        LibRaw data structures (``raw_image``, ``color.black``, ``color.cblack``, ``color.maximum``),
        https://www.libraw.org/docs

    Example:
        >>> from pathlib import Path
        >>> p = Path("../shared/data/raw/Blackmagic.dng")
        >>> raw = read_raw(p) if p.exists() else None  # doctest: +SKIP
        >>> raw.cfa, raw.mosaic.shape  # doctest: +SKIP
        ('RGGB', torch.Size([1, 2176, 4128]))
    """
    p = readable_file(path, "RAW file")
    try:
        import rawpy
    except ImportError as exc:  # pragma: no cover - a hard dependency
        raise StackReadError(f"{p}: rawpy is required to read RAW files: {exc}") from exc
    try:
        with rawpy.imread(str(p)) as raw:
            visible = np.array(raw.raw_image_visible, copy=True)
            colors = np.array(raw.raw_colors_visible, copy=True)
            pattern = np.array(raw.raw_pattern, copy=True) if raw.raw_pattern is not None else None
            desc = raw.color_desc.decode("ascii", "replace")
            black = [float(b) for b in raw.black_level_per_channel]
            white = float(raw.white_level)
            other = raw.other
            exif: dict[str, Any] = {}
            for key, value in (
                ("ExposureTime", other.shutter_speed),
                ("ISO", other.iso_speed),
                ("FNumber", other.aperture),
                ("FocalLength", other.focal_length),
            ):
                if value is not None and np.isfinite(value) and value > 0:
                    exif[key] = float(value)
            try:
                ts = other.timestamp.timestamp()
                if ts > 0:
                    exif["Timestamp"] = float(ts)
            except (AttributeError, OverflowError, OSError, ValueError):
                pass
            wb = [float(v) for v in raw.camera_whitebalance]
            if any(wb):
                exif["CameraWhiteBalance"] = wb
            wb = [float(v) for v in raw.daylight_whitebalance]
            if any(wb):
                exif["DaylightWhiteBalance"] = wb
    except StackReadError:
        raise
    except Exception as exc:  # noqa: BLE001 - rawpy raises LibRawFileUnsupportedError, LibRawIOError, ...
        raise StackReadError(f"{p}: cannot read RAW file: {type(exc).__name__}: {exc}") from exc
    if visible.ndim != 2:
        raise StackReadError(
            f"{p}: expected a single-plane Bayer / X-Trans mosaic, got raw data of shape {visible.shape} "
            "(linear DNG or sRAW files are not mosaics)"
        )
    if visible.size == 0:
        raise StackReadError(f"{p}: the RAW file has an empty visible area")
    blacks = np.asarray(black, dtype=np.float64)
    if colors.max(initial=0) >= len(blacks):
        raise StackReadError(f"{p}: CFA colour index {int(colors.max())} has no black level ({black})")
    black_map = blacks[colors]
    span = white - black_map
    if np.any(span <= 0):
        raise StackReadError(f"{p}: white level {white} is not above the black level(s) {black}")
    mosaic = (visible.astype(np.float64) - black_map) / span
    if clip:
        mosaic = np.clip(mosaic, 0.0, 1.0)
    top = colors[:2, :2].reshape(-1)
    cfa = "".join(desc[i] if i < len(desc) else "?" for i in top.tolist())
    return RawImage(
        path=p,
        mosaic=torch.from_numpy(mosaic.astype(np.float32)[None]),
        cfa=cfa,
        pattern=pattern if pattern is not None else colors[:2, :2].copy(),
        color_desc=desc,
        black_level=black,
        white_level=white,
        exif=exif,
    )
