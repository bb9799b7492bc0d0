"""torchhdr: HDR reconstruction from exposure stacks as batched, device-agnostic PyTorch operators."""

from __future__ import annotations

__version__ = "0.1.0"

from . import core  # noqa: E402,F401
from .core.errors import *  # noqa: E402,F401,F403

from . import color, calibration, imf, align, flow, merge, fusion, tonemap, patchmatch, deghost  # noqa: E402,F401  (registers ops)
from . import metrics, testing  # noqa: E402,F401
from .pipeline import Pipeline, build_op, get_op, list_ops  # noqa: E402,F401
