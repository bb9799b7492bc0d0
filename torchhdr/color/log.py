"""Safe logarithms of radiance (no -inf / NaN at 0)."""

from __future__ import annotations

import torch

from ..core.checks import check_float, check_positive

__all__ = ["exp_radiance", "log_radiance"]


def log_radiance(radiance: torch.Tensor, *, floor: float | None = None) -> torch.Tensor:
    """Natural log of radiance with a floor: ``log(max(radiance, floor))``.

    Any shape. The default floor is ``torch.finfo(dtype).tiny`` (``log`` of 0 is then about -87.3 in float32 and
    -708 in float64, finite). Values below the floor get a zero gradient, values above the exact ``1 / x``.

    Args:
        radiance: float tensor, scene-linear values (>= 0 expected; negatives are floored too).
        floor: smallest value passed to ``log`` (> 0), or None for the dtype's ``tiny``.

    Returns:
        log radiance, same shape and dtype, finite for finite input.

    Raises:
        DTypeError: ``radiance`` is not a floating-point tensor.
        ConfigError: ``floor`` is not a finite number > 0.

    Example:
        >>> log_radiance(torch.tensor([1.0, 0.0]), floor=1e-6)
        tensor([  0.0000, -13.8155])
    """
    check_float(radiance, "radiance")
    f = torch.finfo(radiance.dtype).tiny if floor is None else check_positive(floor, "floor")
    return torch.log(radiance.clamp_min(f))


def exp_radiance(log_rad: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`log_radiance`: ``exp`` clamped to the dtype's largest finite value (never Inf).

    Args:
        log_rad: float tensor of natural-log radiance.

    Returns:
        radiance, same shape and dtype, finite for finite input.

    Raises:
        DTypeError: ``log_rad`` is not a floating-point tensor.

    Example:
        >>> exp_radiance(torch.tensor([0.0, 1000.0]))
        tensor([1.0000e+00, 3.4028e+38])
    """
    check_float(log_rad, "log_rad")
    hi = float(torch.log(torch.tensor(torch.finfo(log_rad.dtype).max, dtype=torch.float64)))
    return torch.exp(log_rad.clamp_max(hi)).clamp_max(torch.finfo(log_rad.dtype).max)
