"""Typed errors of torchhdr.

Every error derives from :class:`TorchHDRError` and also from the builtin exception that fits, so callers that
catch ``ValueError`` / ``TypeError`` / ``OSError`` keep working. Messages say what was expected, what arrived, and
name the argument, file or pipeline step.
"""

from __future__ import annotations

__all__ = [
    "TorchHDRError",
    "ShapeError",
    "DTypeError",
    "DeviceError",
    "ValueRangeError",
    "ExposureError",
    "ConfigError",
    "RegistryError",
    "StackReadError",
    "ImageWriteError",
]


class TorchHDRError(Exception):
    """Base class of all torchhdr errors."""


class ShapeError(TorchHDRError, ValueError):
    """A tensor has the wrong number of dimensions or wrong sizes."""


class DTypeError(TorchHDRError, TypeError):
    """A tensor has the wrong dtype (e.g. integer where float is required)."""


class DeviceError(TorchHDRError, ValueError):
    """Tensors live on different devices, or a requested device is unavailable."""


class ValueRangeError(TorchHDRError, ValueError):
    """Tensor values are outside the allowed domain (NaN/Inf, negative radiance, LDR outside [0, 1])."""


class ExposureError(TorchHDRError, ValueError):
    """Exposure times are missing, non-positive, non-finite, duplicated or of the wrong shape."""


class ConfigError(TorchHDRError, ValueError):
    """A configuration (op arguments, YAML pipeline, CLI override) is invalid."""


class RegistryError(ConfigError):
    """An op name is unknown or registered twice."""


class StackReadError(TorchHDRError, OSError):
    """An exposure stack or image file could not be read or is unusable."""


class ImageWriteError(TorchHDRError, OSError):
    """An output file could not be written."""
