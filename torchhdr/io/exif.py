"""EXIF exposure metadata (exposure time, ISO, aperture) through Pillow.

The exposure of a frame for HDR merging is ``ExposureTime x ISO / 100`` in "ISO-100 seconds": doubling the gain
counts like doubling the time. The aperture is reported but not folded in (stacks are shot at a fixed aperture;
changing it also changes depth of field).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

from ..core.errors import StackReadError
from ._common import readable_file

__all__ = ["read_exif", "exposure_from_exif"]

_EXIF_IFD = 0x8769
# tag id -> name, read from the Exif sub-IFD (and IFD0 as a fallback)
_NUMERIC = {
    0x829A: "ExposureTime",
    0x829D: "FNumber",
    0x9201: "ShutterSpeedValue",  # APEX Tv = -log2(t)
    0x9202: "ApertureValue",  # APEX Av = 2 log2(N)
    0x9204: "ExposureBiasValue",
    0x920A: "FocalLength",
}
_ISO_TAGS = (0x8827, 0x8833, 0x8832)  # PhotographicSensitivity (ISOSpeedRatings), ISOSpeed, RecommendedExposureIndex
_TEXT = {0x010F: "Make", 0x0110: "Model", 0x9003: "DateTimeOriginal", 0x0132: "DateTime"}
_ORIENTATION = 0x0112


def _number(value: Any) -> float | None:
    """A finite float from an EXIF value (int, IFDRational, (num, den) pair or a 1-tuple), else None."""
    if isinstance(value, (tuple, list)):
        if len(value) == 2 and all(isinstance(v, int) for v in value) and value[1] not in (0,):
            value = value[0] / value[1]
        elif len(value) >= 1:
            value = value[0]
        else:
            return None
    try:
        out = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return out if math.isfinite(out) else None


def read_exif(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read the exposure-related EXIF fields of an image (JPEG, TIFF, PNG with eXIf, ...).

    Looks in the Exif sub-IFD (tag 0x8769) first and in IFD0 second. Keys appear only when the file has a usable
    value:

    * ``ExposureTime`` (float, seconds); when absent but the APEX ``ShutterSpeedValue`` Tv is present it is
      derived as ``2 ** -Tv`` and ``ExposureTimeSource`` is ``"ShutterSpeedValue"``;
    * ``ISO`` (float) from PhotographicSensitivity / ISOSpeed / RecommendedExposureIndex;
    * ``FNumber`` (float), or ``2 ** (Av / 2)`` from the APEX ``ApertureValue``;
    * ``ExposureBiasValue`` (EV), ``FocalLength`` (mm), ``Orientation`` (int), ``Make``, ``Model``,
      ``DateTimeOriginal`` / ``DateTime`` (str).

    Args:
        path: the image file.

    Returns:
        dict of the fields found (possibly empty: no EXIF is not an error).

    Raises:
        StackReadError: the file is missing or cannot be opened as an image.

    References:
        JEITA CP-3451 (Exif 2.3), tags 0x829A ExposureTime, 0x829D FNumber, 0x8827 PhotographicSensitivity.

    Example:
        >>> import tempfile, pathlib
        >>> from PIL import Image
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "shot.jpg"
        >>> im = Image.new("RGB", (4, 4)); ex = Image.Exif(); ex.get_ifd(0x8769)[0x829A] = 0.25
        >>> im.save(p, exif=ex)
        >>> read_exif(p)["ExposureTime"]
        0.25
    """
    p = readable_file(path, "EXIF")
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(p) as im:
            exif = im.getexif()
            ifd0 = dict(exif.items())
            try:
                sub = dict(exif.get_ifd(_EXIF_IFD).items())
            except Exception:  # noqa: BLE001 - a broken sub-IFD pointer: keep what IFD0 holds
                sub = {}
    except UnidentifiedImageError as exc:
        raise StackReadError(f"{p}: cannot read EXIF: not an image file Pillow can open ({exc})") from exc
    except (OSError, SyntaxError, ValueError) as exc:
        raise StackReadError(f"{p}: cannot read EXIF: {type(exc).__name__}: {exc}") from exc

    def lookup(tag: int) -> Any:
        return sub[tag] if tag in sub else ifd0.get(tag)

    out: dict[str, Any] = {}
    for tag, name in _NUMERIC.items():
        value = _number(lookup(tag))
        if value is not None:
            out[name] = value
    for tag in _ISO_TAGS:
        value = _number(lookup(tag))
        if value is not None and value > 0:
            out["ISO"] = value
            break
    if "ExposureTime" in out and out["ExposureTime"] <= 0:
        del out["ExposureTime"]
    if "ExposureTime" not in out and "ShutterSpeedValue" in out:
        out["ExposureTime"] = 2.0 ** (-out["ShutterSpeedValue"])
        out["ExposureTimeSource"] = "ShutterSpeedValue"
    if "FNumber" in out and out["FNumber"] <= 0:
        del out["FNumber"]
    if "FNumber" not in out and "ApertureValue" in out:
        out["FNumber"] = 2.0 ** (out["ApertureValue"] / 2.0)
    orientation = ifd0.get(_ORIENTATION)
    if isinstance(orientation, int):
        out["Orientation"] = orientation
    for tag, name in _TEXT.items():
        value = lookup(tag)
        if isinstance(value, bytes):
            value = value.decode("ascii", "replace")
        if isinstance(value, str) and value.strip("\x00 "):
            out[name] = value.strip("\x00 ")
    return out


def exposure_from_exif(exif: Mapping[str, Any]) -> float | None:
    """Exposure of a frame from its EXIF fields: ``ExposureTime x ISO / 100`` (seconds at ISO 100).

    Without ``ISO`` the exposure time alone is returned; without a positive finite ``ExposureTime`` the result is
    ``None`` (the caller decides whether that is an error). The aperture is not folded in.

    Args:
        exif: a mapping as returned by :func:`read_exif`.

    Returns:
        The exposure in seconds (float), or ``None``.

    Example:
        >>> exposure_from_exif({"ExposureTime": 0.125, "ISO": 400.0})
        0.5
        >>> exposure_from_exif({"ExposureTime": 2.0}), exposure_from_exif({})
        (2.0, None)
    """
    t = _number(exif.get("ExposureTime"))
    if t is None or t <= 0:
        return None
    iso = _number(exif.get("ISO"))
    if iso is None or iso <= 0:
        return t
    return t * iso / 100.0
