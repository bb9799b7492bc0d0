"""Radiance RGBE (``.hdr`` / ``.pic``) images, encoded and decoded with numpy.

Each pixel stores an 8-bit mantissa per channel and a shared 8-bit exponent: ``(Rm, Gm, Bm, E)`` decodes to
``c = cm * 2 ** (E - 136)`` (``E = 0`` is black), the convention of Greg Ward's Radiance and of Bruce Walter's
widely used ``rgbe.c`` (so also OpenCV and stb_image). Encoding picks ``E`` from the largest channel with
``frexp`` and truncates the mantissas, so a decoded file re-encodes to the same bytes. Relative precision is
about 2**-8 of the largest channel of each pixel.

The reader handles flat scanlines and new-style run-length encoded scanlines (per scanline: ``2, 2, W >> 8,
W & 255`` and then each of the four byte planes as runs / literals), any of the eight orientations of the
resolution line (``-Y H +X W`` is the usual one), and records header variables (``EXPOSURE``, ``PRIMARIES``,
...). It does not apply ``EXPOSURE`` (like most readers) and does not decode Radiance 1.x "old-style" run
lengths. ``32-bit_rle_xyze`` files are rejected rather than read as RGB.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..core.errors import ConfigError, StackReadError, ValueRangeError
from ._common import image_to_numpy, readable_file, reject_nan
from .atomic import atomic_write

__all__ = ["read_hdr", "write_hdr", "rgbe_encode", "rgbe_decode"]

_RES_RE = re.compile(rb"^([+-])([XY])\s+(\d+)\s+([+-])([XY])\s+(\d+)\s*$")
_MIN_RUN = 4  # shortest run worth a run packet when encoding


def rgbe_decode(rgbe: np.ndarray) -> np.ndarray:
    """Decode ``(..., 4)`` uint8 RGBE to ``(..., 3)`` float32: ``c = m * 2 ** (E - 136)``, black where ``E = 0``.

    Example:
        >>> rgbe_decode(np.array([[128, 64, 0, 129]], dtype=np.uint8)).tolist()
        [[1.0, 0.5, 0.0]]
    """
    rgbe = np.asarray(rgbe)
    e = rgbe[..., 3].astype(np.int32)
    scale = np.where(e > 0, np.ldexp(1.0, e - 136), 0.0)
    return (rgbe[..., :3].astype(np.float64) * scale[..., None]).astype(np.float32)


def rgbe_encode(rgb: np.ndarray) -> np.ndarray:
    """Encode ``(..., 3)`` non-negative finite floats to ``(..., 4)`` uint8 RGBE (mantissas truncated).

    Pixels whose largest channel is below 1e-32 become ``(0, 0, 0, 0)``.

    Raises:
        ValueRangeError: negative, NaN / Inf, or too large (>= 2**127) values.

    Example:
        >>> rgbe_encode(np.array([[1.0, 0.5, 0.0]])).tolist()
        [[128, 64, 0, 129]]
    """
    x = np.asarray(rgb, dtype=np.float64)
    if not np.isfinite(x).all():
        raise ValueRangeError("rgbe_encode: expected finite values, got NaN or Inf")
    if x.size and x.min() < 0:
        raise ValueRangeError(f"rgbe_encode: RGBE stores values >= 0 only, got minimum {x.min():.6g}")
    v = x.max(axis=-1)
    mant, exp = np.frexp(v)
    if v.size and int(exp.max(initial=0)) + 128 > 255:
        raise ValueRangeError(f"rgbe_encode: values up to 2**127 fit RGBE, got maximum {v.max():.6g}")
    nonzero = v >= 1e-32
    scale = np.where(nonzero, mant * 256.0 / np.where(nonzero, v, 1.0), 0.0)
    out = np.zeros(x.shape[:-1] + (4,), dtype=np.uint8)
    out[..., :3] = np.clip(np.floor(x * scale[..., None]), 0, 255).astype(np.uint8)
    out[..., 3] = np.where(nonzero, exp + 128, 0).astype(np.uint8)
    return out


def _parse_header(data: bytes, path: Path) -> tuple[dict[str, Any], int]:
    if not data.startswith(b"#?"):
        raise StackReadError(f"{path}: not a Radiance HDR file: expected the '#?RADIANCE' signature")
    header: dict[str, Any] = {"program": data[2 : data.find(b"\n")].decode("ascii", "replace").strip()}
    pos = data.find(b"\n") + 1
    variables: dict[str, str] = {}
    exposure = 1.0
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            raise StackReadError(f"{path}: truncated Radiance header (no blank line before the resolution line)")
        line = data[pos:end].rstrip(b"\r")
        pos = end + 1
        if not line.strip():
            break
        if line.startswith(b"#"):
            continue
        if b"=" in line:
            key, _, value = line.decode("ascii", "replace").partition("=")
            key, value = key.strip(), value.strip()
            if key == "EXPOSURE":  # may appear several times; the values multiply
                try:
                    exposure *= float(value)
                except ValueError:
                    raise StackReadError(f"{path}: invalid EXPOSURE value {value!r}") from None
            variables[key] = value
    fmt = variables.get("FORMAT", "32-bit_rle_rgbe")
    if fmt != "32-bit_rle_rgbe":
        raise StackReadError(f"{path}: unsupported Radiance FORMAT {fmt!r}; expected 32-bit_rle_rgbe")
    end = data.find(b"\n", pos)
    if end < 0:
        raise StackReadError(f"{path}: truncated Radiance file (no resolution line)")
    m = _RES_RE.match(data[pos:end].strip())
    if not m:
        raise StackReadError(f"{path}: invalid resolution line {data[pos:end][:40]!r}; expected e.g. '-Y 480 +X 640'")
    s1, a1, n1, s2, a2, n2 = m.groups()
    if a1 == a2:
        raise StackReadError(f"{path}: invalid resolution line {data[pos:end][:40]!r}: both axes are {a1.decode()}")
    header.update(
        format=fmt,
        exposure=exposure,
        variables=variables,
        orientation=data[pos:end].strip().decode(),
        axes=((s1.decode(), a1.decode(), int(n1)), (s2.decode(), a2.decode(), int(n2))),
    )
    return header, end + 1


def _decode_scanlines(data: bytes, pos: int, n_lines: int, width: int, path: Path) -> np.ndarray:
    out = np.empty((n_lines, 4, width), dtype=np.uint8)
    mv = memoryview(data)
    size = len(data)
    flat_bytes = width * 4
    rle_ok = 8 <= width <= 0x7FFF
    # fast path: a file with no run-length encoding at all
    if not rle_ok or (size - pos >= 4 and not (data[pos] == 2 and data[pos + 1] == 2 and data[pos + 2] < 128)):
        need = n_lines * flat_bytes
        if size - pos < need:
            raise StackReadError(f"{path}: truncated pixel data: {size - pos} bytes for {need} expected")
        flat = np.frombuffer(data, dtype=np.uint8, count=need, offset=pos).reshape(n_lines, width, 4)
        return np.ascontiguousarray(flat)  # (n_lines, width, 4)
    line = bytearray(width)
    for y in range(n_lines):
        if pos + 4 > size:
            raise StackReadError(f"{path}: truncated pixel data at scanline {y} of {n_lines}")
        if not (data[pos] == 2 and data[pos + 1] == 2 and data[pos + 2] < 128):
            if pos + flat_bytes > size:
                raise StackReadError(f"{path}: truncated pixel data at scanline {y} of {n_lines}")
            out[y] = np.frombuffer(data, dtype=np.uint8, count=flat_bytes, offset=pos).reshape(width, 4).T
            pos += flat_bytes
            continue
        w = (data[pos + 2] << 8) | data[pos + 3]
        if w != width:
            raise StackReadError(f"{path}: scanline {y} has run-length width {w}, expected {width}")
        pos += 4
        for c in range(4):
            x = 0
            while x < width:
                if pos >= size:
                    raise StackReadError(f"{path}: truncated pixel data at scanline {y} of {n_lines}")
                count = data[pos]
                pos += 1
                if count > 128:
                    count -= 128
                    if x + count > width or pos >= size:
                        raise StackReadError(f"{path}: bad run length at scanline {y} (run of {count} at x={x})")
                    line[x : x + count] = bytes((data[pos],)) * count
                    pos += 1
                else:
                    if count == 0 or x + count > width or pos + count > size:
                        raise StackReadError(
                            f"{path}: bad run length at scanline {y} (literal of {count} at x={x})"
                            if pos + count <= size
                            else f"{path}: truncated pixel data at scanline {y} of {n_lines}"
                        )
                    line[x : x + count] = mv[pos : pos + count]
                    pos += count
                x += count
            out[y, c] = np.frombuffer(line, dtype=np.uint8)
    return out.transpose(0, 2, 1)  # (n_lines, width, 4)


def read_hdr(
    path: str | os.PathLike[str], *, return_header: bool = False
) -> torch.Tensor | tuple[torch.Tensor, dict[str, Any]]:
    """Read a Radiance RGBE ``.hdr`` file as a ``(3, H, W)`` float32 tensor (scene-linear, >= 0).

    Args:
        path: the ``.hdr`` file.
        return_header: also return a dict with ``program``, ``format``, ``exposure`` (product of the
            ``EXPOSURE`` values, not applied), ``variables`` (all header variables), ``orientation`` (the
            resolution line), ``height``, ``width``.

    Returns:
        ``(3, H, W)`` float32 CPU tensor in RGB order, top row first; or ``(tensor, header)``.

    Raises:
        StackReadError: missing / truncated / corrupt file, unsupported FORMAT (e.g. XYZE).

    References:
        G. Ward, "Real Pixels", Graphics Gems II (1991) 80-83; Radiance file formats (``color.c``).

    Example:
        >>> import tempfile, pathlib, torch
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.hdr"
        >>> x = torch.tensor([1.0, 0.5, 0.25]).reshape(3, 1, 1).expand(3, 2, 9)
        >>> _ = write_hdr(p, x)
        >>> torch.equal(read_hdr(p), x)
        True
    """
    p = readable_file(path, "Radiance HDR file")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise StackReadError(f"{p}: cannot read file: {exc}") from exc
    header, pos = _parse_header(data, p)
    (s1, a1, n1), (s2, a2, n2) = header["axes"]
    if n1 == 0 or n2 == 0:
        raise StackReadError(f"{p}: empty image ({header['orientation']})")
    rgbe = _decode_scanlines(data, pos, n1, n2, p)  # (slow, fast, 4)
    img = rgbe_decode(rgbe)  # (slow, fast, 3)
    if a1 == "X":  # scanlines are columns
        img = img.transpose(1, 0, 2)
    # rows: '-Y' = top to bottom (Radiance's y axis points up); columns: '+X' = left to right
    y_sign = s1 if a1 == "Y" else s2
    x_sign = s2 if a2 == "X" else s1
    if y_sign == "+":
        img = img[::-1]
    if x_sign == "-":
        img = img[:, ::-1]
    out = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))
    header["height"], header["width"] = out.shape[1], out.shape[2]
    return (out, header) if return_header else out


def _rle_plane(row: np.ndarray) -> bytes:
    """New-style RLE of one byte plane of one scanline; loops over long runs and literal chunks, not pixels."""
    n = row.shape[0]
    starts = np.flatnonzero(np.concatenate(([True], row[1:] != row[:-1])))
    lengths = np.diff(np.concatenate((starts, [n])))
    long_runs = np.flatnonzero(lengths >= _MIN_RUN)
    out = bytearray()
    raw = row.tobytes()

    def literal(a: int, b: int) -> None:
        while a < b:
            k = min(128, b - a)
            out.append(k)
            out.extend(raw[a : a + k])
            a += k

    cursor = 0
    for i in long_runs.tolist():
        s, length = int(starts[i]), int(lengths[i])
        literal(cursor, s)
        value = raw[s]
        while length > 0:
            k = min(127, length)
            out.append(128 + k)
            out.append(value)
            length -= k
        cursor = s + int(lengths[i])
    literal(cursor, n)
    return bytes(out)


def write_hdr(path: str | os.PathLike[str], image: torch.Tensor, *, rle: bool = True) -> Path:
    """Write a ``(3, H, W)`` non-negative float image as a Radiance RGBE ``.hdr`` file, atomically.

    ``(3, H, W)`` or ``(1, 3, H, W)`` -> file with header ``#?RADIANCE``, ``FORMAT=32-bit_rle_rgbe`` and resolution
    line ``-Y H +X W``. Scanlines are run-length encoded (new style) when ``rle`` and ``8 <= W <= 32767``, flat
    otherwise.

    Args:
        path: output file (parent folders are created).
        image: float tensor, RGB, finite and >= 0, any device; not modified.
        rle: run-length encode the scanlines.

    Returns:
        The output path.

    Raises:
        DTypeError / ShapeError: not a float ``(3, H, W)`` / ``(1, 3, H, W)`` tensor.
        ValueRangeError: NaN / Inf, negative values, or values >= 2**127.
        ConfigError: ``rle`` not a bool.
        ImageWriteError: the file system failed (no partial file is left).

    References:
        G. Ward, "Real Pixels", Graphics Gems II (1991) 80-83.

    Example:
        >>> import tempfile, pathlib, torch
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "r.hdr"
        >>> write_hdr(p, torch.rand(3, 4, 16) * 1000).name
        'r.hdr'
    """
    p = Path(path)
    if not isinstance(rle, bool):
        raise ConfigError(f"{p}: rle: expected a bool, got {rle!r}")
    arr = image_to_numpy(image, p, channels=(3,))
    reject_nan(arr, p, inf=True)
    if arr.min() < 0:
        raise ValueRangeError(f"{p}: image: RGBE stores values >= 0 only, got minimum {arr.min():.6g}")
    try:
        rgbe = rgbe_encode(arr.transpose(1, 2, 0))  # (H, W, 4)
    except ValueRangeError as exc:
        raise ValueRangeError(f"{p}: {exc}") from None
    h, w = rgbe.shape[:2]
    head = f"#?RADIANCE\n# written by torchhdr\nFORMAT=32-bit_rle_rgbe\n\n-Y {h} +X {w}\n".encode("ascii")
    if rle and 8 <= w <= 0x7FFF:
        marker = bytes((2, 2, w >> 8, w & 255))
        chunks = [head]
        planes = np.ascontiguousarray(rgbe.transpose(0, 2, 1))  # (H, 4, W)
        for y in range(h):
            chunks.append(marker)
            chunks.extend(_rle_plane(planes[y, c]) for c in range(4))
        payload = b"".join(chunks)
    else:
        payload = head + rgbe.tobytes()
    with atomic_write(p) as tmp:
        tmp.write_bytes(payload)
    return p
