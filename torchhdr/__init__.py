"""torchhdr: HDR reconstruction from exposure stacks as batched, device-agnostic PyTorch operators."""

from __future__ import annotations

__version__ = "0.1.0"

from . import core  # noqa: E402
from .core.errors import *  # noqa: E402,F401,F403
