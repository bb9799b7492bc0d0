"""File input / output: the only part of torchhdr that touches files.

* :mod:`~torchhdr.io.image`: 8/16-bit PNG, TIFF, JPEG <-> ``(C, H, W)`` float32 in [0, 1].
* :mod:`~torchhdr.io.exif`: exposure time, ISO, aperture from EXIF.
* :mod:`~torchhdr.io.stack`: a folder of frames (+ ``stack.yaml``) -> :class:`Stack`, batches of stacks.
* :mod:`~torchhdr.io.exr`: OpenEXR (``OpenEXR.File`` API) <-> ``(C, H, W)`` float32.
* :mod:`~torchhdr.io.radiance`: Radiance RGBE ``.hdr`` <-> ``(3, H, W)`` float32.
* :mod:`~torchhdr.io.raw`: camera RAW -> normalised Bayer mosaic (rawpy).
* :mod:`~torchhdr.io.emor`: the EMoR camera-response basis files (Grossberg & Nayar 2004).
* :mod:`~torchhdr.io.atomic`: atomic writes used by every writer.

Readers raise :class:`~torchhdr.core.errors.StackReadError` naming the file; writers raise
:class:`~torchhdr.core.errors.ImageWriteError` and never leave partial files.
"""

from __future__ import annotations

from .atomic import atomic_write
from .emor import EMoRBasis, InvEMoRBasis, read_emor, read_invemor
from .exif import exposure_from_exif, read_exif
from .exr import ExrInfo, ExrPartInfo, luminance_weights, read_exr, read_exr_header, write_exr
from .image import ImageInfo, read_image, read_image_info, write_image
from .radiance import read_hdr, rgbe_decode, rgbe_encode, write_hdr
from .raw import RawImage, read_raw
from .stack import SIDECAR_KEYS, SIDECAR_NAME, Stack, batch_stacks, find_stacks, list_frames, read_stack

__all__ = [
    "atomic_write",
    "EMoRBasis",
    "InvEMoRBasis",
    "read_emor",
    "read_invemor",
    "ImageInfo",
    "read_image",
    "read_image_info",
    "write_image",
    "read_exif",
    "exposure_from_exif",
    "Stack",
    "SIDECAR_NAME",
    "SIDECAR_KEYS",
    "list_frames",
    "read_stack",
    "find_stacks",
    "batch_stacks",
    "ExrInfo",
    "ExrPartInfo",
    "read_exr",
    "read_exr_header",
    "write_exr",
    "luminance_weights",
    "read_hdr",
    "write_hdr",
    "rgbe_encode",
    "rgbe_decode",
    "RawImage",
    "read_raw",
]
