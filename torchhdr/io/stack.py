"""Exposure stacks on disk: a folder of frames plus exposure times -> tensors.

A stack is a folder holding the frames (PNG / JPEG / TIFF, 8 or 16 bit; file names ending in ``.png``, ``.jpg``,
``.jpeg``, ``.tif`` or ``.tiff`` in any letter case; other files are ignored). Exposure times come from, in this
order:

1. a ``stack.yaml`` sidecar in the folder::

       images: [a.png, b.png, c.png]     # optional; frames in this order (else sorted file names)
       exposure_times: [0.25, 1, 4]      # seconds; numbers or "1/8"-style strings
       reference: 1                      # optional index of the reference frame

   (keys other than these are an error);
2. the ``exposures`` argument (frames in sorted file-name order, Python string order);
3. EXIF: ``ExposureTime x ISO / 100`` per frame.

Frames keep the order they are listed in (sidecar) or sorted file-name order; they are not re-sorted by exposure.
``metadata["order"]`` says whether the exposures increase, decrease or neither, and ``metadata["source"]`` where
they came from.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import torch

from ..core.errors import StackReadError
from ._common import IMAGE_SUFFIXES
from .exif import exposure_from_exif, read_exif
from .image import _decode, _samples_to_codes, _samples_to_float

__all__ = ["Stack", "SIDECAR_NAME", "SIDECAR_KEYS", "list_frames", "read_stack", "find_stacks", "batch_stacks"]

SIDECAR_NAME = "stack.yaml"
SIDECAR_KEYS = ("images", "exposure_times", "reference")


@dataclass
class Stack:
    """One exposure stack read from a folder.

    Attributes:
        path: the folder.
        names: frame file names (relative to ``path``), in frame order.
        images: ``(N, C, H, W)`` float32 in [0, 1], or uint8 codes ``z = 255 x`` when read with ``codes=True``
            (every frame 8-bit).
        exposure: ``(N,)`` float64 exposure times in seconds (ISO-100 seconds when taken from EXIF), or ``None``
            when read with ``require_exposure=False`` from a stack without exposure information.
        reference: index of the reference frame from the sidecar, or ``None``.
        metadata: ``source`` ("sidecar" | "explicit" | "exif" | "none"), ``order`` ("increasing" | "decreasing" |
            "unordered" | "single"), ``sort_index`` (frame indices from shortest to longest exposure), ``bits``
            (per-frame bit depth), ``formats``, ``exif`` (per-frame dicts, when read), ``sidecar`` (path or None),
            ``ignored_files`` (image files in the folder not listed in the sidecar).
    """

    path: Path
    names: list[str]
    images: torch.Tensor
    exposure: torch.Tensor | None
    reference: int | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:  # keep the tensors out of the repr
        n, c, h, w = self.images.shape
        return (
            f"Stack(path={str(self.path)!r}, frames={n}, channels={c}, height={h}, width={w}, "
            f"exposure={self.exposure.tolist()}, reference={self.reference}, source={self.metadata.get('source')!r})"
        )


def _is_frame(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")


def list_frames(path: str | os.PathLike[str]) -> list[str]:
    """File names of the frames in a folder (image suffixes, case-insensitive, hidden files skipped), sorted.

    Args:
        path: a folder.

    Returns:
        Sorted list of file names (Python string order).

    Raises:
        StackReadError: ``path`` is not a folder or cannot be listed.

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp()); _ = (d / "b.JPG").write_bytes(b""); _ = (d / "a.txt").write_text("")
        >>> list_frames(d)
        ['b.JPG']
    """
    d = Path(path)
    if not d.is_dir():
        raise StackReadError(f"{d}: expected a stack folder, got {'a file' if d.exists() else 'a missing path'}")
    try:
        return sorted(p.name for p in d.iterdir() if _is_frame(p))
    except OSError as exc:
        raise StackReadError(f"{d}: cannot list the folder: {exc}") from exc


def _parse_time(value: Any, where: str) -> float:
    if isinstance(value, bool):
        raise StackReadError(f"{where}: expected an exposure time in seconds, got {value!r}")
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        try:
            return float(Fraction(value.strip()))
        except (ValueError, ZeroDivisionError):
            pass
        try:
            return float(value)
        except ValueError:
            pass
    raise StackReadError(f"{where}: expected an exposure time in seconds (number or 'a/b'), got {value!r}")


def _read_sidecar(path: Path) -> dict[str, Any]:
    import yaml

    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise StackReadError(f"{path}: cannot read the sidecar: {exc}") from exc
    except yaml.YAMLError as exc:
        raise StackReadError(f"{path}: invalid YAML: {exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise StackReadError(f"{path}: expected a mapping with keys {', '.join(SIDECAR_KEYS)}, got {type(data).__name__}")
    unknown = [k for k in data if k not in SIDECAR_KEYS]
    if unknown:
        raise StackReadError(
            f"{path}: unknown key(s) {', '.join(map(repr, unknown))}; valid keys: {', '.join(SIDECAR_KEYS)}"
        )
    out: dict[str, Any] = {}
    if data.get("images") is not None:
        images = data["images"]
        if not isinstance(images, list) or not all(isinstance(n, str) and n for n in images):
            raise StackReadError(f"{path}: images: expected a list of file names, got {images!r}"[:300])
        if not images:
            raise StackReadError(f"{path}: images: expected at least one file name, got an empty list")
        dup = sorted({n for n in images if images.count(n) > 1})
        if dup:
            raise StackReadError(f"{path}: images: file(s) listed more than once: {', '.join(dup)}")
        out["images"] = images
    if data.get("exposure_times") is not None:
        times = data["exposure_times"]
        if not isinstance(times, list):
            raise StackReadError(f"{path}: exposure_times: expected a list of seconds, got {times!r}"[:300])
        out["exposure_times"] = [_parse_time(t, f"{path}: exposure_times[{i}]") for i, t in enumerate(times)]
    if data.get("reference") is not None:
        ref = data["reference"]
        if isinstance(ref, bool) or not isinstance(ref, int):
            raise StackReadError(f"{path}: reference: expected an int frame index, got {ref!r}")
        out["reference"] = ref
    return out


def _check_times(times: Sequence[float], names: Sequence[str], where: str) -> None:
    if len(times) != len(names):
        raise StackReadError(
            f"{where}: exposure count mismatch: {len(times)} exposure time(s) for {len(names)} frame(s) "
            f"({', '.join(names)})"[:600]
        )
    for name, t in zip(names, times):
        if not math.isfinite(t):
            raise StackReadError(f"{where}: exposure time of {name} is not finite: {t!r}")
        if t <= 0:
            raise StackReadError(f"{where}: exposure time of {name} must be > 0 seconds, got {t!r}")
    seen: dict[float, str] = {}
    for name, t in zip(names, times):
        if t in seen:
            raise StackReadError(f"{where}: duplicate exposure time {t!r} s for {seen[t]} and {name}")
        seen[t] = name


def _order(times: Sequence[float]) -> str:
    if len(times) < 2:
        return "single"
    diffs = [b - a for a, b in zip(times[:-1], times[1:])]
    if all(d > 0 for d in diffs):
        return "increasing"
    if all(d < 0 for d in diffs):
        return "decreasing"
    return "unordered"


def read_stack(
    path: str | os.PathLike[str],
    *,
    exposures: Sequence[float] | None = None,
    require_exposure: bool = True,
    codes: bool = False,
) -> Stack:
    """Read an exposure stack from a folder: frames as tensors plus exposure times in seconds.

    ``folder -> Stack(images (N, C, H, W) float32 in [0, 1], exposure (N,) float64)``. See the module docstring
    for the folder layout and the order of exposure sources (``stack.yaml`` sidecar > ``exposures`` > EXIF).
    When a sidecar gives exposure times, ``exposures`` is ignored with a warning. A sidecar may list ``images``
    without ``exposure_times`` (then the times come from ``exposures`` or EXIF, in the sidecar's frame order) or
    ``exposure_times`` without ``images`` (then the frames are the sorted image files of the folder).

    Args:
        path: the stack folder.
        exposures: exposure times in seconds for the frames in sorted file-name order (or in the sidecar's
            ``images`` order when a sidecar lists images but no times).
        require_exposure: when False, a stack with no exposure information at all (no sidecar times, no
            ``exposures``, and no EXIF exposure in ANY frame) is read with ``exposure=None`` and
            ``metadata["source"] = "none"`` (for calibrators that estimate exposure ratios); a stack where only some
            frames have EXIF exposure is still an error.
        codes: when every frame is 8-bit, keep the samples as uint8 codes ``z = 255 x`` (``images`` uint8, a
            quarter of the float32 memory; for ops that take codes, e.g. ``fusion.mertens`` and ``align.mtb``);
            a stack with any 16-bit frame is read as float32 as usual (``metadata["bits"]`` says which).

    Returns:
        :class:`Stack`.

    Raises:
        StackReadError: not a folder; no frames; a frame unreadable; frames of different sizes or channel counts
            (names both files and sizes); a sidecar that is not valid YAML, has unknown keys (lists the valid
            ones), lists a missing image or a bad reference index; exposure count mismatch; a frame without
            exposure information (named); non-positive, NaN/Inf or duplicate exposure times.

    Example:
        >>> import tempfile, pathlib, torch
        >>> from torchhdr.io import write_image
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> for i in range(3):
        ...     _ = write_image(d / f"f{i}.png", torch.full((3, 4, 6), 0.2 * (i + 1)))
        >>> s = read_stack(d, exposures=[0.01, 0.04, 0.16])
        >>> s.images.shape, s.exposure.tolist(), s.metadata["source"], s.metadata["order"]
        (torch.Size([3, 3, 4, 6]), [0.01, 0.04, 0.16], 'explicit', 'increasing')
    """
    folder = Path(path)
    frames_on_disk = list_frames(folder)
    sidecar_path = folder / SIDECAR_NAME
    sidecar: dict[str, Any] = _read_sidecar(sidecar_path) if sidecar_path.is_file() else {}
    metadata: dict[str, Any] = {"sidecar": sidecar_path if sidecar_path.is_file() else None}

    if "images" in sidecar:
        names = list(sidecar["images"])
        for name in names:
            if not (folder / name).is_file():
                raise StackReadError(f"{sidecar_path}: listed image {name!r} not found in {folder}")
        listed = set(names)
        metadata["ignored_files"] = [n for n in frames_on_disk if n not in listed]
    else:
        names = frames_on_disk
        metadata["ignored_files"] = []
    if not names:
        raise StackReadError(
            f"{folder}: no frames found (expected image files ending in {', '.join(IMAGE_SUFFIXES)}, any case)"
        )

    # ---- frames
    images: list[torch.Tensor] = []
    bits: list[int] = []
    formats: list[str] = []
    for name in names:
        try:
            arr, info = _decode(folder / name)
        except StackReadError as exc:
            raise StackReadError(f"{folder}: frame {name} unreadable: {exc}") from exc
        img = _samples_to_codes(arr) if codes and info.bits == 8 else _samples_to_float(arr, info)
        if images:
            c0, h0, w0 = images[0].shape
            c, h, w = img.shape
            if (h, w) != (h0, w0):
                raise StackReadError(
                    f"{folder}: frames differ in size: {names[0]} is {w0}x{h0} (WxH) but {name} is {w}x{h}"
                )
            if c != c0:
                raise StackReadError(
                    f"{folder}: frames differ in channel count: {names[0]} has {c0} channel(s) but {name} has {c}"
                )
        images.append(img)
        bits.append(info.bits)
        formats.append(info.format)
    if codes and any(b != 8 for b in bits):  # a 16-bit frame: the whole stack as float32 (z / 255, as read_image)
        images = [img.to(torch.float32).div_(255.0) if img.dtype == torch.uint8 else img for img in images]
    metadata["bits"] = bits
    metadata["formats"] = formats

    # ---- exposure times
    if "exposure_times" in sidecar:
        times = sidecar["exposure_times"]
        source = "sidecar"
        where = str(sidecar_path)
        if exposures is not None:
            warnings.warn(
                f"{sidecar_path} gives exposure times; the exposures argument is ignored", UserWarning, stacklevel=2
            )
    elif exposures is not None:
        if isinstance(exposures, (str, bytes)) or not isinstance(exposures, Sequence):
            raise StackReadError(f"{folder}: exposures: expected a sequence of seconds, got {type(exposures).__name__}")
        times = [_parse_time(t, f"{folder}: exposures[{i}]") for i, t in enumerate(exposures)]
        source = "explicit"
        where = f"{folder}: exposures argument"
    else:
        times = []
        exifs = []
        missing = []
        for name in names:
            try:
                exif = read_exif(folder / name)
            except StackReadError as exc:
                raise StackReadError(f"{folder}: cannot read EXIF of {name}: {exc}") from exc
            exifs.append(exif)
            t = exposure_from_exif(exif)
            if t is None:
                missing.append(name)
            times.append(t)
        metadata["exif"] = exifs
        source = "exif"
        where = str(folder)
        if missing and (require_exposure or len(missing) < len(names)):
            raise StackReadError(
                f"{folder}: missing exposure for frame {missing[0]}: no {SIDECAR_NAME} exposure_times, no exposures "
                "argument, and no EXIF ExposureTime in the file"
            )
        if missing:
            times = None
            source = "none"
    if times is not None:
        _check_times(times, names, where)

    reference = sidecar.get("reference")
    if reference is not None and not 0 <= reference < len(names):
        raise StackReadError(f"{sidecar_path}: reference: expected an index in [0, {len(names) - 1}], got {reference}")

    metadata["source"] = source
    if times is None:
        metadata["order"] = "unknown"
        metadata["sort_index"] = list(range(len(names)))
    else:
        metadata["order"] = _order(times)
        metadata["sort_index"] = sorted(range(len(times)), key=lambda i: times[i])
    return Stack(
        path=folder,
        names=names,
        images=torch.stack(images),
        exposure=None if times is None else torch.tensor(times, dtype=torch.float64),
        reference=reference,
        metadata=metadata,
    )


def find_stacks(path: str | os.PathLike[str]) -> list[Path]:
    """The stack folders under ``path``.

    A folder that holds frames is one stack (``[path]``); a folder that holds no frames but has sub-folders that
    do is a collection, and its frame-holding sub-folders are returned sorted by name (one level deep; hidden
    folders skipped).

    Args:
        path: a stack folder or a folder of stack folders.

    Returns:
        List of stack folders.

    Raises:
        StackReadError: ``path`` is not a folder, or neither it nor any sub-folder holds frames.

    Example:
        >>> import tempfile, pathlib, torch
        >>> from torchhdr.io import write_image
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> for s in ("b", "a"):
        ...     _ = write_image(root / s / "f0.png", torch.zeros(1, 2, 2))
        >>> [p.name for p in find_stacks(root)]
        ['a', 'b']
    """
    root = Path(path)
    if list_frames(root):
        return [root]
    try:
        subs = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    except OSError as exc:
        raise StackReadError(f"{root}: cannot list the folder: {exc}") from exc
    stacks = [p for p in subs if list_frames(p)]
    if not stacks:
        raise StackReadError(
            f"{root}: no stack found: neither the folder nor its {len(subs)} sub-folder(s) hold image files "
            f"({', '.join(IMAGE_SUFFIXES)})"
        )
    return stacks


def batch_stacks(stacks: Sequence[Stack]) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Stack several :class:`Stack` objects into a batch.

    ``[Stack (N, C, H, W)] * B -> images (B, N, C, H, W) float32 (uint8 for stacks read as codes), exposure
    (B, N) float64``.

    Args:
        stacks: one or more stacks that agree in N, C, H and W.

    Returns:
        ``(images, exposure)``; ``exposure`` is None when a stack was read without exposure times
        (``read_stack(..., require_exposure=False)``).

    Raises:
        StackReadError: the list is empty, or two stacks differ in frame count / channels / size (names both
            stacks and their shapes).

    Example:
        >>> s = Stack(Path("a"), ["x.png"], torch.zeros(1, 3, 2, 2), torch.ones(1, dtype=torch.float64))
        >>> images, exposure = batch_stacks([s, s])
        >>> images.shape, exposure.shape
        (torch.Size([2, 1, 3, 2, 2]), torch.Size([2, 1]))
    """
    stacks = list(stacks)
    if not stacks:
        raise StackReadError("batch_stacks: expected at least one stack, got an empty list")
    first = stacks[0]
    for s in stacks[1:]:
        if tuple(s.images.shape) != tuple(first.images.shape):
            n0, c0, h0, w0 = first.images.shape
            n, c, h, w = s.images.shape
            raise StackReadError(
                f"batch_stacks: stacks differ in (N, C, H, W): {first.path} has ({n0}, {c0}, {h0}, {w0}) but "
                f"{s.path} has ({n}, {c}, {h}, {w}); batch only stacks of equal frame count, channels and size"
            )
    for s in stacks:
        if s.exposure is not None and tuple(s.exposure.shape) != (s.images.shape[0],):
            raise StackReadError(f"batch_stacks: {s.path}: exposure shape {tuple(s.exposure.shape)} does not match N")
    images = torch.stack([s.images for s in stacks])
    if any(s.exposure is None for s in stacks):
        return images, None
    exposure = torch.stack([s.exposure.to(torch.float64) for s in stacks])
    return images, exposure
