"""OpenEXR images (scene-linear radiance) to and from ``(C, H, W)`` float32 tensors.

Only the ``OpenEXR.File`` API of the OpenEXR Python bindings (3.3 and later) is used: the older
``OpenEXR.InputFile(...).header()`` API crashes the interpreter on several of the official sample images.

Channel selection when reading (``channels=None``), per part:

1. ``R``, ``G``, ``B`` present -> ``(3, H, W)`` in R, G, B order (``A`` and any other channel are dropped);
2. else ``Y``, ``RY``, ``BY`` present (luminance-chroma images) -> converted to RGB, ``(3, H, W)``: the
   chroma planes are upsampled to full resolution by linear interpolation and
   ``R = (RY + 1) Y``, ``B = (BY + 1) Y``, ``G = (Y - wr R - wb B) / wg`` with the luminance weights
   ``(wr, wg, wb)`` of the file's ``chromaticities`` (Rec. 709 when absent); OpenEXR's own RGBA interface
   reconstructs chroma with a longer filter, so values near chroma edges can differ slightly;
3. else ``Y`` present -> ``(1, H, W)``;
4. else every channel, in the order the file stores them (alphabetical by name), ``(C, H, W)``.

Pass ``channels=[...]`` to read named channels in a given order instead (raw values, no conversion). Subsampled
channels are upsampled to full resolution by linear interpolation. ``half`` and ``uint`` samples are returned as
float32 (``uint`` values above 2**24 lose precision). NaN and Inf stored in a file are returned as they are (the
ops reject them with a ValueRangeError when the data reach them). The data window is returned (``window="data"``)
or pasted into the display window with zeros outside (``window="display"``). Multi-resolution (mip / rip map)
files return their full-resolution level. Deep images are not supported (StackReadError).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..core.errors import ConfigError, StackReadError, ValueRangeError
from ._common import image_to_numpy, readable_file, reject_nan
from .atomic import atomic_write

__all__ = ["ExrPartInfo", "ExrInfo", "read_exr", "read_exr_header", "write_exr", "luminance_weights"]

_REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)
_HALF_MAX = 65504.0
_COMPRESSIONS = ("none", "rle", "zips", "zip", "piz", "pxr24", "b44", "b44a", "dwaa", "dwab")


def _openexr():
    try:
        import OpenEXR
    except ImportError as exc:  # pragma: no cover - a hard dependency
        raise StackReadError(f"the OpenEXR package (>= 3.3) is required for EXR files: {exc}") from exc
    if not hasattr(OpenEXR, "File"):  # pragma: no cover
        raise StackReadError("OpenEXR >= 3.3 (with the OpenEXR.File API) is required for EXR files")
    return OpenEXR


@dataclass(frozen=True)
class ExrPartInfo:
    """Header summary of one part of an EXR file.

    Attributes:
        index: part index.
        name: part name (``None`` for unnamed single-part files).
        type: ``"scanlineimage"``, ``"tiledimage"``, ``"deepscanline"`` or ``"deeptile"``.
        channels: channel names as stored (alphabetical).
        sampling: ``{name: (x_sampling, y_sampling)}``.
        data_window: ``((x_min, y_min), (x_max, y_max))`` inclusive pixel bounds of the stored pixels.
        display_window: same for the display window.
        height: data-window height.
        width: data-window width.
        compression: compression name (``"zip"``, ``"piz"``, ...).
        chromaticities: ``(rx, ry, gx, gy, bx, by, wx, wy)`` or ``None`` when the file has none.
        multiresolution: whether the part is a mip- or rip-map (level 0 is read).
    """

    index: int
    name: str | None
    type: str
    channels: tuple[str, ...]
    sampling: dict[str, tuple[int, int]]
    data_window: tuple[tuple[int, int], tuple[int, int]]
    display_window: tuple[tuple[int, int], tuple[int, int]]
    height: int
    width: int
    compression: str
    chromaticities: tuple[float, ...] | None
    multiresolution: bool


@dataclass(frozen=True)
class ExrInfo:
    """Header summary of an EXR file: its path and parts."""

    path: Path
    parts: tuple[ExrPartInfo, ...]


def _box(value: Any) -> tuple[tuple[int, int], tuple[int, int]]:
    lo, hi = value
    return (int(lo[0]), int(lo[1])), (int(hi[0]), int(hi[1]))


def _enum_name(value: Any) -> str:
    name = getattr(value, "name", str(value))
    return str(name).split(".")[-1]


def _part_info(index: int, header: dict[str, Any]) -> ExrPartInfo:
    dw = _box(header["dataWindow"])
    disp = _box(header.get("displayWindow", header["dataWindow"]))
    chans = list(header.get("channels", []))
    names = tuple(c.name for c in chans)
    sampling = {c.name: (int(c.xSampling), int(c.ySampling)) for c in chans}
    comp = _enum_name(header.get("compression", "NO_COMPRESSION")).replace("_COMPRESSION", "").lower()
    chroma = header.get("chromaticities")
    tiles = header.get("tiles")
    multires = tiles is not None and _enum_name(getattr(tiles, "mode", "ONE_LEVEL")) != "ONE_LEVEL"
    return ExrPartInfo(
        index=index,
        name=header.get("name"),
        type=_enum_name(header.get("type", "scanlineimage")),
        channels=names,
        sampling=sampling,
        data_window=dw,
        display_window=disp,
        height=dw[1][1] - dw[0][1] + 1,
        width=dw[1][0] - dw[0][0] + 1,
        compression="none" if comp == "no" else comp,
        chromaticities=tuple(float(v) for v in chroma) if chroma is not None else None,
        multiresolution=multires,
    )


def read_exr_header(path: str | os.PathLike[str]) -> ExrInfo:
    """Read the headers of an EXR file (all parts) without decoding pixels.

    Args:
        path: the ``.exr`` file.

    Returns:
        :class:`ExrInfo` with one :class:`ExrPartInfo` per part.

    Raises:
        StackReadError: missing file, not an EXR file, or a header OpenEXR cannot parse.

    References:
        OpenEXR file layout, https://openexr.com/en/latest/OpenEXRFileLayout.html

    Example:
        >>> import tempfile, pathlib, torch
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "x.exr"
        >>> _ = write_exr(p, torch.ones(3, 2, 4))
        >>> part = read_exr_header(p).parts[0]
        >>> part.channels, part.height, part.width
        (('B', 'G', 'R'), 2, 4)
    """
    p = readable_file(path, "EXR file")
    OpenEXR = _openexr()
    try:
        f = OpenEXR.File(str(p), header_only=True)
        parts = tuple(_part_info(i, dict(part.header)) for i, part in enumerate(f.parts))
    except Exception as exc:  # noqa: BLE001 - the bindings raise RuntimeError / ValueError / KeyError
        raise StackReadError(f"{p}: cannot read EXR header: {type(exc).__name__}: {exc}") from exc
    if not parts:
        raise StackReadError(f"{p}: cannot read EXR header: the file has no parts (truncated or not an EXR file)")
    return ExrInfo(p, parts)


def luminance_weights(chromaticities: Sequence[float] | None = None) -> tuple[float, float, float]:
    """RGB -> Y weights ``(wr, wg, wb)`` (summing to 1) of a set of primaries and white point.

    The weights are the Y row of the RGB -> XYZ matrix. Each primary's XYZ is ``k_i (x_i, y_i, 1 - x_i - y_i)``;
    the scales ``k = P^-1 W`` (``P`` with those chromaticity vectors as columns) make RGB = (1, 1, 1) the white
    point ``W = (wx / wy, 1, (1 - wx - wy) / wy)``, and ``w_i = k_i y_i / sum(k y)``. A primary on the y = 0 line
    (as in XYZ-encoded files) is fine; only the white point needs ``wy != 0``.

    Args:
        chromaticities: ``(rx, ry, gx, gy, bx, by, wx, wy)``; ``None`` = Rec. 709 / sRGB primaries, D65.

    Returns:
        ``(wr, wg, wb)``.

    Raises:
        ConfigError: not 8 numbers, a white point with y = 0, or collinear primaries.

    References:
        SMPTE RP 177-1993 (derivation of the RGB to XYZ matrix); OpenEXR ``RgbaYca::computeYw``.

    Example:
        >>> [round(w, 4) for w in luminance_weights()]
        [0.2126, 0.7152, 0.0722]
    """
    c = _REC709_CHROMATICITIES if chromaticities is None else tuple(float(v) for v in chromaticities)
    if len(c) != 8:
        raise ConfigError(f"chromaticities: expected 8 numbers (rx, ry, gx, gy, bx, by, wx, wy), got {len(c)}")
    xy = np.array(c, dtype=np.float64).reshape(4, 2)
    if xy[3, 1] == 0:
        raise ConfigError(f"chromaticities: expected a white point with non-zero y, got {c}")
    prim = np.stack([xy[:3, 0], xy[:3, 1], 1 - xy[:3, 0] - xy[:3, 1]], axis=0)  # (3, 3): columns = primaries
    wx, wy = xy[3]
    white = np.array([wx / wy, 1.0, (1 - wx - wy) / wy])
    try:
        k = np.linalg.solve(prim, white)
    except np.linalg.LinAlgError as exc:
        raise ConfigError(f"chromaticities: degenerate (collinear) primaries {c}") from exc
    yk = k * xy[:3, 1]
    total = float(yk.sum())
    if not np.isfinite(total) or total == 0:
        raise ConfigError(f"chromaticities: degenerate primaries {c}")
    w = yk / total
    return float(w[0]), float(w[1]), float(w[2])


def _upsample_axis(a: np.ndarray, axis: int, origin: int, step: int, size: int) -> np.ndarray:
    """Linear interpolation of samples at absolute coords ``first, first + step, ...`` to ``origin .. origin+size-1``."""
    n = a.shape[axis]
    first = -(-origin // step) * step  # first multiple of step >= origin
    u = (np.arange(origin, origin + size, dtype=np.float64) - first) / step
    u = np.clip(u, 0.0, n - 1)
    i0 = np.floor(u).astype(np.int64)
    i1 = np.minimum(i0 + 1, n - 1)
    w = (u - i0).astype(np.float32)
    shape = [1] * a.ndim
    shape[axis] = size
    w = w.reshape(shape)
    return np.take(a, i0, axis=axis) * (1 - w) + np.take(a, i1, axis=axis) * w


def _plane(pixels: np.ndarray, sampling: tuple[int, int], info: ExrPartInfo, name: str, path: Path) -> np.ndarray:
    a = np.asarray(pixels)
    if a.ndim != 2:
        raise StackReadError(f"{path}: channel {name!r}: expected a 2-D plane, got shape {a.shape}")
    a = a.astype(np.float32)
    sx, sy = sampling
    (x0, y0), _ = info.data_window
    if sy != 1 or a.shape[0] != info.height:
        a = _upsample_axis(a, 0, y0, sy, info.height)
    if sx != 1 or a.shape[1] != info.width:
        a = _upsample_axis(a, 1, x0, sx, info.width)
    return a


def read_exr(
    path: str | os.PathLike[str],
    *,
    part: int | str = 0,
    channels: Sequence[str] | None = None,
    window: str = "data",
    return_channels: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, list[str]]:
    """Read an OpenEXR image as a float32 tensor.

    ``file -> (C, H, W)``: RGB(A) -> ``(3, H, W)``, luminance-chroma -> RGB ``(3, H, W)``, Y -> ``(1, H, W)``,
    anything else -> all channels in stored (alphabetical) order; see the module docstring for the rules.
    Values are returned as stored (scene-linear, unbounded; NaN / Inf kept).

    Args:
        path: the ``.exr`` file.
        part: part index (0-based) or part name of a multi-part file.
        channels: explicit channel names to read, in this order (raw values, no RGB conversion).
        window: ``"data"`` (the stored data window) or ``"display"`` (data pasted into the display window,
            zeros elsewhere).
        return_channels: also return the channel names of the output planes (``["R", "G", "B"]``, ...).

    Returns:
        ``(C, H, W)`` float32 CPU tensor, or ``(tensor, names)`` when ``return_channels``.

    Raises:
        StackReadError: missing / corrupt / truncated file, no such part (lists the parts), a requested channel
            that is missing (lists the available ones), a deep part, or a part without channels.
        ConfigError: ``part`` / ``channels`` / ``window`` of the wrong type or value.

    References:
        OpenEXR technical introduction (luminance / chroma images, ``RY = (R - Y) / Y``, ``BY = (B - Y) / Y``),
        https://openexr.com/en/latest/TechnicalIntroduction.html

    Example:
        >>> import tempfile, pathlib, torch
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "hdr.exr"
        >>> x = torch.rand(3, 4, 5) * 100
        >>> _ = write_exr(p, x)
        >>> torch.equal(read_exr(p), x)
        True
    """
    if isinstance(part, bool) or not isinstance(part, (int, str)):
        raise ConfigError(f"part: expected a part index (int) or name (str), got {type(part).__name__}")
    if window not in ("data", "display"):
        raise ConfigError(f"window: expected 'data' or 'display', got {window!r}")
    if channels is not None and (
        isinstance(channels, str) or not all(isinstance(c, str) for c in channels) or not list(channels)
    ):
        raise ConfigError(f"channels: expected a non-empty list of channel names, got {channels!r}")
    header = read_exr_header(path)
    p = header.path
    parts = header.parts
    if isinstance(part, str):
        match = [q for q in parts if q.name == part]
        if not match:
            names = ", ".join(repr(q.name) for q in parts)
            raise StackReadError(f"{p}: no part named {part!r}; parts: {names}")
        info = match[0]
    else:
        if not 0 <= part < len(parts):
            names = ", ".join(f"{q.index}={q.name!r}" for q in parts)
            raise StackReadError(f"{p}: part {part} out of range; the file has {len(parts)} part(s): {names}")
        info = parts[part]
    if info.type.startswith("deep"):
        raise StackReadError(f"{p}: part {info.index} is a deep image ({info.type}); deep data are not supported")
    if not info.channels:
        raise StackReadError(f"{p}: part {info.index} has no channels")
    available = set(info.channels)

    convert_yc = False
    if channels is not None:
        missing = [c for c in channels if c not in available]
        if missing:
            raise StackReadError(
                f"{p}: part {info.index}: channel(s) {', '.join(map(repr, missing))} not found; available: "
                f"{', '.join(info.channels)}"
            )
        wanted = list(channels)
    elif {"R", "G", "B"} <= available:
        wanted = ["R", "G", "B"]
    elif {"Y", "RY", "BY"} <= available:
        wanted, convert_yc = ["Y", "RY", "BY"], True
    elif "Y" in available:
        wanted = ["Y"]
    else:
        wanted = list(info.channels)

    OpenEXR = _openexr()
    try:
        f = OpenEXR.File(str(p), separate_channels=True)
        fparts = f.parts
        if len(fparts) != len(parts):
            raise StackReadError(f"{p}: pixel data of {len(parts)} part(s) expected, {len(fparts)} decoded (truncated?)")
        chans = fparts[info.index].channels
        planes = {}
        for name in wanted:
            ch = chans.get(name)
            if ch is None or ch.pixels is None:
                raise StackReadError(f"{p}: part {info.index}: no pixel data for channel {name!r} (truncated file?)")
            planes[name] = _plane(ch.pixels, info.sampling.get(name, (1, 1)), info, name, p)
    except StackReadError:
        raise
    except Exception as exc:  # noqa: BLE001 - RuntimeError / ValueError from the bindings
        raise StackReadError(f"{p}: cannot read EXR pixels: {type(exc).__name__}: {exc}") from exc

    if convert_yc:
        wr, wg, wb = luminance_weights(info.chromaticities)
        y, ry, by = (planes[k].astype(np.float64) for k in ("Y", "RY", "BY"))
        r = (ry + 1.0) * y
        b = (by + 1.0) * y
        g = (y - wr * r - wb * b) / wg
        data = np.stack([r, g, b]).astype(np.float32)
        out_names = ["R", "G", "B"]
    else:
        data = np.stack([planes[k] for k in wanted]).astype(np.float32, copy=False)
        out_names = list(wanted)

    if window == "display":
        (dx0, dy0), (dx1, dy1) = info.display_window
        (x0, y0), (x1, y1) = info.data_window
        canvas = np.zeros((data.shape[0], dy1 - dy0 + 1, dx1 - dx0 + 1), dtype=np.float32)
        # overlap of the data window with the display window, in absolute pixel coordinates
        ox0, oy0, ox1, oy1 = max(x0, dx0), max(y0, dy0), min(x1, dx1), min(y1, dy1)
        if ox0 <= ox1 and oy0 <= oy1:
            canvas[:, oy0 - dy0 : oy1 - dy0 + 1, ox0 - dx0 : ox1 - dx0 + 1] = data[
                :, oy0 - y0 : oy1 - y0 + 1, ox0 - x0 : ox1 - x0 + 1
            ]
        data = canvas
    out = torch.from_numpy(np.ascontiguousarray(data))
    return (out, out_names) if return_channels else out


def write_exr(
    path: str | os.PathLike[str],
    image: torch.Tensor,
    *,
    half: bool = False,
    channels: Sequence[str] | None = None,
    compression: str = "zip",
) -> Path:
    """Write a ``(C, H, W)`` float image as a single-part scanline OpenEXR file, atomically.

    ``(C, H, W)`` or ``(1, C, H, W)`` -> file. Channel names default to ``R, G, B`` for ``C = 3`` and ``Y`` for
    ``C = 1``; other channel counts need ``channels``. Float32 samples round-trip exactly; half samples round to
    the nearest half-precision value (relative error <= 2**-11 in the normal range).

    Args:
        path: output ``.exr`` file (parent folders are created).
        image: float tensor, any device, finite (Inf allowed, NaN rejected); not modified.
        half: store 16-bit half floats instead of 32-bit floats.
        channels: channel names, one per plane (unique, non-empty).
        compression: one of ``none, rle, zips, zip, piz, pxr24, b44, b44a, dwaa, dwab`` (``pxr24`` is lossy for
            float, ``b44`` / ``dwa*`` are lossy).

    Returns:
        The output path.

    Raises:
        DTypeError / ShapeError: not a float ``(C, H, W)`` / ``(1, C, H, W)`` tensor.
        ValueRangeError: NaN values, or (``half``) finite values beyond the half range +-65504.
        ConfigError: bad ``channels`` or ``compression``.
        ImageWriteError: OpenEXR or the file system failed (no partial file is left).

    Example:
        >>> import tempfile, pathlib, torch
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "y.exr"
        >>> write_exr(p, torch.ones(1, 1, 3, 3), half=True).name
        'y.exr'
    """
    p = Path(path)
    if compression not in _COMPRESSIONS:
        raise ConfigError(f"{p}: compression: expected one of {', '.join(_COMPRESSIONS)}, got {compression!r}")
    if not isinstance(half, bool):
        raise ConfigError(f"{p}: half: expected a bool, got {half!r}")
    arr = image_to_numpy(image, p, channels=None)
    c = arr.shape[0]
    if channels is None:
        if c == 3:
            names = ["R", "G", "B"]
        elif c == 1:
            names = ["Y"]
        else:
            raise ConfigError(f"{p}: channels: an image with C = {c} planes needs explicit channel names")
    else:
        if isinstance(channels, str) or not all(isinstance(n, str) and n for n in channels):
            raise ConfigError(f"{p}: channels: expected a list of non-empty names, got {channels!r}")
        names = list(channels)
        if len(names) != c:
            raise ConfigError(f"{p}: channels: expected {c} names for C = {c} planes, got {len(names)}: {names}")
        if len(set(names)) != len(names):
            raise ConfigError(f"{p}: channels: names must be unique, got {names}")
    reject_nan(arr, p)
    if half:
        finite = np.isfinite(arr)
        big = np.abs(np.where(finite, arr, 0.0)) > _HALF_MAX
        if big.any():
            raise ValueRangeError(
                f"{p}: image: {int(big.sum())} finite value(s) beyond the half-float range +-{_HALF_MAX:g} "
                f"(max |x| = {float(np.abs(arr[finite]).max()):.6g}); write with half=False"
            )
    dtype = np.float16 if half else np.float32
    OpenEXR = _openexr()
    comp = getattr(OpenEXR, "NO_COMPRESSION" if compression == "none" else f"{compression.upper()}_COMPRESSION")
    planes = {n: np.ascontiguousarray(arr[i].astype(dtype)) for i, n in enumerate(names)}
    header = {"compression": comp, "type": OpenEXR.scanlineimage}
    with atomic_write(p) as tmp:
        OpenEXR.File(header, planes).write(str(tmp))
    return p
