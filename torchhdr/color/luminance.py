"""Luminance of linear RGB images (Rec. 709 / BT.601 weights)."""

from __future__ import annotations

import torch

from ..core.checks import check_choice, check_float
from ..core.errors import ShapeError

__all__ = ["LUMINANCE_WEIGHTS", "luminance"]

#: RGB -> luminance weights (R, G, B)
LUMINANCE_WEIGHTS: dict[str, tuple[float, float, float]] = {
    "rec709": (0.2126, 0.7152, 0.0722),  # ITU-R BT.709 / sRGB primaries, linear light
    "bt601": (0.299, 0.587, 0.114),  # ITU-R BT.601 luma weights (kornia's rgb_to_grayscale, OpenCV's RGB2GRAY)
}


def luminance(image: torch.Tensor, *, weights: str = "rec709") -> torch.Tensor:
    """Luminance (weighted sum of R, G, B) of a linear image or stack.

    ``(B, C, H, W) -> (B, 1, H, W)`` or ``(B, N, C, H, W) -> (B, N, 1, H, W)``; the channel dimension is ``-3``.
    ``C = 1`` passes through (a copy). Linear in the input, so radiance stays radiance.

    Args:
        image: float tensor ``(B, C, H, W)`` or ``(B, N, C, H, W)`` with ``C`` in ``(1, 3)``, channels in RGB order.
        weights: ``"rec709"`` (0.2126, 0.7152, 0.0722; for scene-linear sRGB/Rec. 709 primaries) or ``"bt601"``
            (0.299, 0.587, 0.114).

    Returns:
        luminance with channel size 1, same dtype and device.

    Raises:
        DTypeError: ``image`` is not a floating-point tensor.
        ShapeError: ``image`` is not 4-D / 5-D or has a channel count other than 1 or 3.
        ConfigError: unknown ``weights``.

    References:
        ITU-R Recommendation BT.709-6 (2015), item 3.2; ITU-R BT.601-7 (2011).

    Example:
        >>> luminance(torch.ones(2, 3, 4, 4)).shape
        torch.Size([2, 1, 4, 4])
        >>> round(float(luminance(torch.tensor([1.0, 0.0, 0.0]).view(1, 3, 1, 1))), 4)
        0.2126
    """
    check_float(image, "image")
    check_choice(weights, "weights", tuple(LUMINANCE_WEIGHTS))
    if image.dim() not in (4, 5):
        raise ShapeError(f"image: expected a (B, C, H, W) or (B, N, C, H, W) tensor, got shape {tuple(image.shape)}")
    c = image.shape[-3]
    if c == 1:
        return image.clone()
    if c != 3:
        raise ShapeError(f"image: expected 1 or 3 channels (dim -3), got {c} in shape {tuple(image.shape)}")
    wr, wg, wb = LUMINANCE_WEIGHTS[weights]
    # three fused passes on a fresh (.., 1, H, W) buffer instead of a (.., 3, H, W) product temporary
    y = image.narrow(-3, 0, 1) * wr
    y.add_(image.narrow(-3, 1, 1), alpha=wg)  # in place on our own buffer (autograd-safe: add needs no saved input)
    y.add_(image.narrow(-3, 2, 1), alpha=wb)
    return y
