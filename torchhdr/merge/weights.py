"""Merge weighting functions (more follow in the weights issue).

Each takes pixel values ``Z`` in [0, 1] of any shape and returns non-negative weights of the same shape. The
overall scale of a weighting function does not matter to a normalised merge (eq. 3.14 divides by the weight sum);
what matters is its shape and its *clip floor*, the weight it gives to clipped values (0 for the hat, OpenCV's
epsilon for ``"opencv"``): merges count a frame as informative for a pixel only when its weight is above the floor.
"""

from __future__ import annotations

import torch

from ..core.checks import check_choice, check_float

__all__ = ["MERGE_WEIGHTS", "merge_weights", "weight_floor", "weights_hat", "weights_opencv"]

#: names accepted by :func:`merge_weights` and the ``weights=`` argument of the merges
MERGE_WEIGHTS = ("hat", "opencv")

#: OpenCV's epsilon at levels 0 and 255 (``triangleWeights`` in ``modules/photo/src/hdr_common.cpp``, OpenCV >= 4.9)
_OPENCV_EPS = 1e-6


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


def weights_opencv(values: torch.Tensor) -> torch.Tensor:
    """OpenCV's ``MergeDebevec`` triangle weights as a function of values in [0, 1].

    Values are quantised to 8-bit levels ``k = round(255 z)``; ``w = k`` for ``1 <= k <= 127``, ``255 - k`` for
    ``128 <= k <= 254`` and ``1e-6`` at ``k = 0`` and ``k = 255``, all divided by 255 (the scale does not change a
    merge). This is ``triangleWeights()`` of OpenCV 4.9+ / 5.x (verified against the installed OpenCV 5.1 by
    inverting ``cv2.MergeDebevec`` on two-frame stacks); OpenCV 3.x-4.8 used ``k + 1`` / ``256 - k`` instead, which
    gives no level a near-zero weight. Piecewise constant: the gradient with respect to ``values`` is 0.

    Args:
        values: pixel values in [0, 1], any shape (clamped to [0, 1] before quantisation).

    Returns:
        weights, same shape and dtype, in ``[1e-6 / 255, 127 / 255]``.

    Raises:
        DTypeError: ``values`` is not a floating-point tensor.

    References:
        OpenCV ``modules/photo/src/hdr_common.cpp`` (``triangleWeights``) and ``merge.cpp`` (``MergeDebevec``).

    Example:
        >>> w = weights_opencv(torch.tensor([0.0, 1 / 255, 127 / 255, 128 / 255, 254 / 255, 1.0])) * 255
        >>> w.round(decimals=3).tolist(), bool(w[0] > 0)
        ([0.0, 1.0, 127.0, 127.0, 1.0, 0.0], True)
    """
    check_float(values, "values")
    k = values.detach().clamp(0.0, 1.0).mul(255.0).round_()
    return torch.minimum(k, 255.0 - k).clamp_min_(_OPENCV_EPS).div_(255.0)


def merge_weights(values: torch.Tensor, *, weights: str = "hat") -> torch.Tensor:
    """Dispatch to a named weighting function: ``"hat"`` (:func:`weights_hat` on [0, 1]) or ``"opencv"``
    (:func:`weights_opencv`).

    Args:
        values: pixel values in [0, 1], any shape.
        weights: name, one of :data:`MERGE_WEIGHTS`.

    Returns:
        weights, same shape and dtype, >= 0.

    Raises:
        ConfigError: unknown ``weights``.

    Example:
        >>> merge_weights(torch.tensor([0.5]), weights="hat")
        tensor([0.5000])
    """
    check_choice(weights, "weights", MERGE_WEIGHTS)
    if weights == "hat":
        return weights_hat(values)
    return weights_opencv(values)


def weight_floor(weights: str, dtype: torch.dtype = torch.float32) -> float:
    """The weight a named function gives to clipped values: merges treat ``w <= floor`` as "no information".

    Example:
        >>> weight_floor("hat")
        0.0
    """
    check_choice(weights, "weights", MERGE_WEIGHTS)
    if weights == "hat":
        return 0.0
    return float(torch.tensor(_OPENCV_EPS, dtype=dtype) / 255.0)
