"""Merge weighting functions (more follow in the weights issue).

Each takes pixel values ``Z`` in [0, 1] of any shape and returns non-negative weights of the same shape.
"""

from __future__ import annotations

import torch

__all__ = ["weights_hat"]


def weights_hat(values: torch.Tensor, *, low: float = 0.0, high: float = 1.0) -> torch.Tensor:
    """Debevec & Malik's hat (triangle) weight (seed 002 eq. 3.15).

    ``w(z) = z - low`` for ``z <= (low + high) / 2``, ``high - z`` above, and 0 outside ``[low, high]``.

    Args:
        values: pixel values in [0, 1], any shape.
        low, high: the ends of the hat (``0, 1`` by default; colour-hdri uses ``0.01, 0.99``).

    Returns:
        weights, same shape and dtype, >= 0.

    References:
        P. E. Debevec and J. Malik, "Recovering High Dynamic Range Radiance Maps from Photographs", SIGGRAPH 1997.

    Example:
        >>> weights_hat(torch.tensor([0.0, 0.25, 0.5, 1.0]))
        tensor([0.0000, 0.2500, 0.5000, 0.0000])
    """
    mid = 0.5 * (low + high)
    w = torch.where(values <= mid, values - low, high - values)
    return w.clamp_min(0.0)
