"""8- and 16-bit LDR images (PNG, TIFF, JPEG) to and from ``(C, H, W)`` float tensors in [0, 1].

Readers normalise by the bit depth of the samples (``uint8 / 255``, ``uint16 / 65535``), return grey images as
``C = 1`` and colour images as ``C = 3`` (alpha is dropped, palettes are expanded to RGB). Pixel data are returned as
stored: no EXIF orientation is applied and no colour management is done.

Libraries used:

* PNG and JPEG: Pillow. Pillow decodes 16-bit grey PNGs natively but reduces 16-bit RGB / RGBA / grey+alpha
  PNGs to 8 bits; for those the PNG is decoded by Pillow's own PNG decoder with raw modes that keep the high and the
  low byte of every sample (two passes for RGB / RGBA, one for grey+alpha), which gives the exact 16-bit values
  (checked against libpng through OpenCV in the tests). If that fails, OpenCV is used when importable.
* TIFF: tifffile (grey or RGB, chunky or planar, 8 or 16 bit); other TIFF flavours (palette, min-is-white, CMYK,
  YCbCr, compressions that need ``imagecodecs``) fall back to Pillow.

Writers go through :func:`torchhdr.io.atomic.atomic_write`.
"""

from __future__ import annotations

import dataclasses
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..core.errors import ConfigError, ImageWriteError, StackReadError
from ._common import image_to_numpy, readable_file, reject_nan, sniff
from .atomic import atomic_write

__all__ = ["ImageInfo", "read_image", "read_image_info", "write_image"]

_WRITE_FORMATS = {".png": "PNG", ".tif": "TIFF", ".tiff": "TIFF", ".jpg": "JPEG", ".jpeg": "JPEG"}
_PNG_COLOR_TYPES = {0: "L", 2: "RGB", 3: "P", 4: "LA", 6: "RGBA"}


@dataclass(frozen=True)
class ImageInfo:
    """What :func:`read_image` found in a file (and how it normalised it).

    Attributes:
        path: the file.
        format: ``"PNG"``, ``"TIFF"``, ``"JPEG"`` (or another Pillow format name).
        bits: 8 or 16, the sample depth used to normalise (values are divided by ``2**bits - 1``). PNG greys
            stored with 1, 2 or 4 bits are expanded to 8 bits by the decoder and report 8.
        channels: channels returned (1 = grey, 3 = RGB).
        height: image height in pixels.
        width: image width in pixels.
        mode: the stored colour layout (``"L"``, ``"LA"``, ``"RGB"``, ``"RGBA"``, ``"P"``, ``"CMYK"``, ...).
        alpha: whether an alpha channel was present (and dropped).
    """

    path: Path
    format: str
    bits: int
    channels: int
    height: int
    width: int
    mode: str
    alpha: bool


# ----------------------------------------------------------------------------------------------------------- PNG


def _png_header(path: Path) -> tuple[int, int, int, int, int]:
    """(width, height, bit depth, colour type, interlace) from the IHDR chunk."""
    with open(path, "rb") as fh:
        head = fh.read(33)
    if len(head) < 33 or head[12:16] != b"IHDR":
        raise StackReadError(f"{path}: cannot read PNG: missing or truncated IHDR header")
    width, height, depth, ctype, _comp, _filt, interlace = struct.unpack(">IIBBBBB", head[16:29])
    return width, height, depth, ctype, interlace


def _pillow_raw(path: Path, rawmode: str) -> np.ndarray:
    """Decode a PNG with Pillow's decoder but a different raw (unpacking) mode of the same bits per pixel."""
    from PIL import Image

    with Image.open(path) as im:
        tile = im.tile[0]
        args = tile.args
        new_args = rawmode if isinstance(args, str) else (rawmode, *tuple(args)[1:])
        im.tile = [tile._replace(args=new_args)]
        im.load()
        return np.asarray(im)


def _png16_colour_pillow(path: Path, ctype: int) -> np.ndarray:
    """Exact 16-bit samples of an RGB / RGBA / grey+alpha PNG through Pillow's PNG decoder; (H, W, C) uint16."""
    if ctype == 4:  # grey+alpha, 32 bits per pixel: unpack the four bytes as R, G, B, A
        raw = _pillow_raw(path, "RGBA").astype(np.uint16)
        return raw[..., 0:1] * 256 + raw[..., 1:2]
    mode = "RGB" if ctype == 2 else "RGBA"
    hi = _pillow_raw(path, f"{mode};16B").astype(np.uint16)  # high bytes of the big-endian samples
    lo = _pillow_raw(path, f"{mode};16L").astype(np.uint16)  # the "little-endian" unpacker takes the other byte
    if hi.shape != lo.shape or hi.ndim != 3:
        raise StackReadError(f"{path}: unexpected decoder output shapes {hi.shape} / {lo.shape}")
    return (hi * 256 + lo)[..., :3]


def _png16_colour_cv2(path: Path, ctype: int) -> np.ndarray:
    import cv2  # optional dependency

    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if arr is None or arr.dtype != np.uint16:
        raise StackReadError(f"{path}: OpenCV could not decode the 16-bit PNG")
    if arr.ndim == 2:
        return arr[..., None]
    if ctype == 4:
        return arr[..., :1]
    return np.ascontiguousarray(arr[..., 2::-1])  # BGR(A) -> RGB


def _read_png16_colour(path: Path, ctype: int) -> np.ndarray:
    try:
        return _png16_colour_pillow(path, ctype)
    except Exception as exc:  # noqa: BLE001 - any decoder failure: try OpenCV, else report the first reason
        first = exc
    try:
        return _png16_colour_cv2(path, ctype)
    except ImportError:
        pass
    except Exception:  # noqa: BLE001
        pass
    raise StackReadError(f"{path}: cannot read 16-bit PNG: {type(first).__name__}: {first}") from first


def _encode_png(arr: np.ndarray) -> bytes:
    """Minimal PNG encoder (filter 0, zlib) for (H, W) or (H, W, C) uint8 / uint16 arrays; C in 1, 3."""
    if arr.ndim == 2:
        arr = arr[..., None]
    h, w, c = arr.shape
    depth = 16 if arr.dtype == np.uint16 else 8
    ctype = {1: 0, 3: 2}[c]
    rows = arr.astype(">u2" if depth == 16 else np.uint8).reshape(h, -1).view(np.uint8)
    data = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()

    def chunk(kind: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))

    ihdr = struct.pack(">IIBBBBB", w, h, depth, ctype, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(data, 6)) + chunk(b"IEND", b"")


# ------------------------------------------------------------------------------------------------------- Pillow


def _from_pillow_image(im, path: Path, fmt: str) -> tuple[np.ndarray, ImageInfo]:  # noqa: ANN001 - PIL.Image
    """Normalise an opened Pillow image to an (H, W, C) uint8/uint16 array with C in (1, 3)."""
    mode = im.mode
    alpha = mode in ("LA", "La", "PA", "RGBA", "RGBa") or (mode == "P" and "transparency" in im.info)
    if mode in ("I;16", "I;16B", "I;16L", "I;16N"):
        arr, bits = np.asarray(im).astype(np.uint16)[..., None], 16
    elif mode == "I":
        a = np.asarray(im)
        if fmt == "PNG" and a.size and a.min() >= 0 and a.max() <= 65535:
            arr, bits = a.astype(np.uint16)[..., None], 16
        else:
            raise StackReadError(f"{path}: cannot read image: 32-bit integer samples (mode 'I') are not supported")
    elif mode == "F":
        raise StackReadError(
            f"{path}: cannot read image: floating-point samples (mode 'F'); read HDR data with read_exr / read_hdr"
        )
    elif mode in ("1", "L"):
        arr, bits = np.asarray(im.convert("L"))[..., None], 8
    elif mode in ("LA", "La"):
        arr, bits = np.asarray(im)[..., :1], 8
    elif mode in ("RGB", "RGBA", "RGBX", "RGBa"):
        arr, bits = np.asarray(im)[..., :3], 8
    else:  # P, PA, CMYK, YCbCr, LAB, HSV, ...
        arr, bits = np.asarray(im.convert("RGB")), 8
    arr = np.ascontiguousarray(arr)
    info = ImageInfo(path, fmt, bits, arr.shape[2], arr.shape[0], arr.shape[1], mode, alpha)
    return arr, info


def _read_pillow(path: Path, fmt: str | None) -> tuple[np.ndarray, ImageInfo]:
    from PIL import Image

    with Image.open(path) as im:
        im.load()
        return _from_pillow_image(im, path, fmt or (im.format or "unknown"))


def _read_png(path: Path) -> tuple[np.ndarray, ImageInfo]:
    width, height, depth, ctype, _ = _png_header(path)
    if depth == 16 and ctype in (2, 4, 6):
        arr = _read_png16_colour(path, ctype)
        mode = _PNG_COLOR_TYPES[ctype]
        if arr.shape[:2] != (height, width):
            raise StackReadError(f"{path}: decoded size {arr.shape[:2]} does not match the header {(height, width)}")
        return arr, ImageInfo(path, "PNG", 16, arr.shape[2], height, width, mode, ctype in (4, 6))
    arr, info = _read_pillow(path, "PNG")
    return arr, dataclasses.replace(info, mode=_PNG_COLOR_TYPES.get(ctype, info.mode))


# --------------------------------------------------------------------------------------------------------- TIFF


def _tiff_layout(page) -> tuple[int, bool, str, int] | None:  # noqa: ANN001 - tifffile.TiffPage
    """(channels kept, alpha, mode, bits) for grey / RGB 8- or 16-bit pages that tifffile decodes; else None."""
    photometric = int(page.photometric)
    dtype = np.dtype(page.dtype) if page.dtype is not None else None
    if photometric not in (1, 2) or dtype not in (np.dtype(np.uint8), np.dtype(np.uint16)):
        return None
    n = int(page.samplesperpixel)
    if photometric == 2 and n < 3:
        return None
    keep = 3 if photometric == 2 else 1
    alpha = n > keep
    mode = ("RGBA" if alpha else "RGB") if photometric == 2 else ("LA" if alpha else "L")
    return keep, alpha, mode, 16 if dtype == np.uint16 else 8


def _read_tiff(path: Path) -> tuple[np.ndarray, ImageInfo]:
    import tifffile

    reason = ""
    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages.first
            layout = _tiff_layout(page)
            if layout is not None:
                keep, alpha, mode, bits = layout
                arr = page.asarray()
                if arr.ndim == 3 and page.axes.startswith("S"):
                    arr = np.moveaxis(arr, 0, -1)
                if arr.ndim == 2:
                    arr = arr[..., None]
                if arr.ndim != 3 or arr.shape[2] < keep:
                    raise StackReadError(f"{path}: cannot read TIFF: unexpected sample layout {page.axes} {arr.shape}")
                arr = np.ascontiguousarray(arr[..., :keep])
                return arr, ImageInfo(path, "TIFF", bits, keep, arr.shape[0], arr.shape[1], mode, alpha)
            reason = f"photometric {int(page.photometric)}, dtype {page.dtype}, {page.samplesperpixel} samples"
    except StackReadError:
        raise
    except Exception as exc:  # noqa: BLE001 - fall back to Pillow, keep the reason
        reason = f"{type(exc).__name__}: {exc}"
    try:
        return _read_pillow(path, "TIFF")
    except StackReadError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise StackReadError(
            f"{path}: cannot read TIFF: tifffile: {reason}; Pillow: {type(exc).__name__}: {exc}"
        ) from exc


# --------------------------------------------------------------------------------------------------- public API


def _decode(path: str | os.PathLike[str]) -> tuple[np.ndarray, ImageInfo]:
    p = readable_file(path, "image")
    fmt = sniff(p)
    try:
        if fmt == "PNG":
            return _read_png(p)
        if fmt == "TIFF":
            return _read_tiff(p)
        if fmt in ("EXR", "HDR"):
            raise StackReadError(f"{p}: cannot read as an LDR image: this is an {fmt} file; use read_exr / read_hdr")
        return _read_pillow(p, fmt)
    except StackReadError:
        raise
    except Exception as exc:  # noqa: BLE001 - every decoder failure becomes a typed error naming the file
        kind = fmt or "image"
        raise StackReadError(f"{p}: cannot read {kind}: {type(exc).__name__}: {exc}") from exc


def read_image(path: str | os.PathLike[str], *, return_info: bool = False) -> torch.Tensor | tuple[torch.Tensor, ImageInfo]:
    """Read an 8- or 16-bit PNG / TIFF / JPEG as a float32 tensor in [0, 1].

    ``file -> (C, H, W)`` with ``C = 1`` for grey and ``C = 3`` for colour images. Samples are divided by
    ``2**bits - 1`` (255 or 65535); alpha is dropped; palette images are expanded to RGB; CMYK / YCbCr are converted
    to RGB by Pillow. The format is detected from the file's content, not its name.

    Args:
        path: the image file.
        return_info: also return an :class:`ImageInfo` (format, bit depth, stored mode, alpha).

    Returns:
        ``(C, H, W)`` float32 tensor on the CPU, or ``(tensor, info)`` when ``return_info``.

    Raises:
        StackReadError: the file is missing, a folder, truncated, corrupt, not an image, or holds samples this
            reader does not handle (float or 32-bit integer); the message names the file and the reason.

    References:
        PNG: ISO/IEC 15948 (W3C PNG specification). TIFF 6.0 specification (Adobe, 1992).

    Example:
        >>> import tempfile, pathlib, torch
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "ramp.png"
        >>> _ = write_image(p, torch.linspace(0, 1, 256).reshape(1, 1, 256), bits=16)
        >>> img, info = read_image(p, return_info=True)
        >>> img.shape, img.dtype, info.bits
        (torch.Size([1, 1, 256]), torch.float32, 16)
    """
    arr, info = _decode(path)
    out = _samples_to_float(arr, info)
    return (out, info) if return_info else out


def _samples_to_float(arr: np.ndarray, info: ImageInfo) -> torch.Tensor:
    """Decoded ``(H, W, C)`` uint8 / uint16 samples -> ``(C, H, W)`` float32 in [0, 1] (``/ (2**bits - 1)``)."""
    scale = np.float32(65535.0 if info.bits == 16 else 255.0)
    return torch.from_numpy(np.ascontiguousarray(arr.transpose(2, 0, 1)).astype(np.float32) / scale)


def _samples_to_codes(arr: np.ndarray) -> torch.Tensor:
    """Decoded ``(H, W, C)`` uint8 samples -> ``(C, H, W)`` uint8 codes, as stored."""
    return torch.from_numpy(np.ascontiguousarray(arr.transpose(2, 0, 1)))


def _png_has_trns(path: Path) -> bool:
    """Whether a tRNS (transparency) chunk precedes the image data."""
    with open(path, "rb") as fh:
        fh.seek(8)
        while True:
            head = fh.read(8)
            if len(head) < 8:
                return False
            length, kind = struct.unpack(">I4s", head)
            if kind == b"tRNS":
                return True
            if kind in (b"IDAT", b"IEND"):
                return False
            fh.seek(length + 4, os.SEEK_CUR)


def read_image_info(path: str | os.PathLike[str]) -> ImageInfo:
    """Describe an image file (format, bit depth, channels returned, size, stored mode) without keeping pixels.

    PNG files and grey / RGB 8- or 16-bit TIFFs are described from their headers alone (pixel data are not
    decoded, so a file truncated inside its pixel data is not detected here); other files are decoded.

    Args:
        path: the image file.

    Returns:
        :class:`ImageInfo`, the same as ``read_image(path, return_info=True)[1]``.

    Raises:
        StackReadError: as :func:`read_image` (for header-only files: missing, unreadable or invalid headers).

    Example:
        >>> import tempfile, pathlib, torch
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "grey.tif"
        >>> _ = write_image(p, torch.zeros(1, 4, 5), bits=16)
        >>> info = read_image_info(p)
        >>> info.format, info.bits, info.channels, info.height, info.width
        ('TIFF', 16, 1, 4, 5)
    """
    p = readable_file(path, "image")
    fmt = sniff(p)
    try:
        if fmt == "PNG":
            width, height, depth, ctype, _ = _png_header(p)
            if ctype not in _PNG_COLOR_TYPES:
                raise StackReadError(f"{p}: cannot read PNG: invalid colour type {ctype}")
            channels = 1 if ctype in (0, 4) else 3
            bits = 16 if depth == 16 else 8
            alpha = ctype in (4, 6) or (ctype == 3 and _png_has_trns(p))
            return ImageInfo(p, "PNG", bits, channels, height, width, _PNG_COLOR_TYPES[ctype], alpha)
        if fmt == "TIFF":
            import tifffile

            with tifffile.TiffFile(p) as tif:
                page = tif.pages.first
                layout = _tiff_layout(page)
                if layout is not None:
                    keep, alpha, mode, bits = layout
                    return ImageInfo(p, "TIFF", bits, keep, int(page.imagelength), int(page.imagewidth), mode, alpha)
    except StackReadError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise StackReadError(f"{p}: cannot read {fmt} header: {type(exc).__name__}: {exc}") from exc
    return _decode(p)[1]


def write_image(
    path: str | os.PathLike[str],
    image: torch.Tensor,
    *,
    bits: int = 8,
    quality: int = 95,
) -> Path:
    """Write a ``(C, H, W)`` image in [0, 1] as an 8- or 16-bit PNG / TIFF or an 8-bit JPEG, atomically.

    ``(C, H, W)`` or ``(1, C, H, W)`` with ``C = 1`` (grey) or ``C = 3`` (RGB) -> file. Values are clipped to
    [0, 1], scaled by ``2**bits - 1`` and rounded to the nearest integer, so :func:`read_image` returns the input
    to within half a code value (exactly, for inputs on the code grid). The format comes from the suffix
    (``.png``, ``.tif``, ``.tiff``, ``.jpg``, ``.jpeg``; case-insensitive). 16-bit RGB PNGs are written with OpenCV
    when importable, else with a small built-in PNG encoder; other cases with Pillow (PNG, JPEG) and tifffile
    (TIFF).

    Args:
        path: output file; its parent folders are created.
        image: float tensor ``(C, H, W)`` or ``(1, C, H, W)``, any device; not modified.
        bits: 8 or 16 (16 only for PNG and TIFF).
        quality: JPEG quality 1..100 (ignored for PNG / TIFF).

    Returns:
        The output path.

    Raises:
        DTypeError: ``image`` is not a floating-point tensor.
        ShapeError: not ``(C, H, W)`` / ``(1, C, H, W)`` with C in 1, 3.
        ValueRangeError: ``image`` contains NaN.
        ConfigError: unsupported suffix, ``bits`` not 8 / 16, 16 bits for JPEG, bad ``quality``.
        ImageWriteError: the encoder or the file system failed (no partial file is left behind).

    Example:
        >>> import tempfile, pathlib, torch
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "out" / "img.png"
        >>> write_image(p, torch.rand(3, 8, 8)).name
        'img.png'
    """
    p = Path(path)
    fmt = _WRITE_FORMATS.get(p.suffix.lower())
    if fmt is None:
        raise ConfigError(
            f"{p}: unsupported image suffix {p.suffix!r}; expected one of {', '.join(sorted(set(_WRITE_FORMATS)))}"
        )
    if isinstance(bits, bool) or bits not in (8, 16):
        raise ConfigError(f"{p}: bits: expected 8 or 16, got {bits!r}")
    if fmt == "JPEG" and bits != 8:
        raise ConfigError(f"{p}: bits: JPEG stores 8 bits only, got bits={bits}; write PNG or TIFF for 16 bits")
    if isinstance(quality, bool) or not isinstance(quality, int) or not 1 <= quality <= 100:
        raise ConfigError(f"{p}: quality: expected an int in 1..100, got {quality!r}")
    arr = image_to_numpy(image, p)
    reject_nan(arr, p)
    peak = 65535.0 if bits == 16 else 255.0
    q = np.rint(np.clip(arr, 0.0, 1.0) * peak).astype(np.uint16 if bits == 16 else np.uint8)
    hwc = np.ascontiguousarray(q.transpose(1, 2, 0))
    grey = hwc.shape[2] == 1
    with atomic_write(p) as tmp:
        if fmt == "TIFF":
            import tifffile

            tifffile.imwrite(tmp, hwc[..., 0] if grey else hwc, photometric="minisblack" if grey else "rgb")
        elif fmt == "PNG" and bits == 16 and not grey:
            _write_png16_rgb(tmp, hwc, p)
        else:
            from PIL import Image

            pil = Image.fromarray(hwc[..., 0] if grey else hwc)
            if fmt == "JPEG":
                pil.save(tmp, format="JPEG", quality=quality)
            else:
                pil.save(tmp, format="PNG")
    return p


def _write_png16_rgb(tmp: Path, hwc: np.ndarray, final: Path) -> None:
    try:
        import cv2  # optional dependency
    except ImportError:
        tmp.write_bytes(_encode_png(hwc))
        return
    if not cv2.imwrite(str(tmp), np.ascontiguousarray(hwc[..., ::-1])):
        raise ImageWriteError(f"{final}: OpenCV failed to encode the 16-bit PNG")
