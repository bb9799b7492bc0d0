"""Camera response look-up tables: differentiable apply ``g(Z)`` and inverse.

A response LUT is an inverse camera response ``g: [0, 1] -> linear`` sampled at ``L`` evenly spaced levels
``z_i = i / (L - 1)``, shape ``(B, C, L)`` (or ``(C, L)``, broadcast over the batch). Values are relative exposure
(``g(Z) / t`` is radiance up to a global scale). Debevec & Malik's log response is ``log g``.
"""

from __future__ import annotations

import torch

from ..core.checks import check_float, check_ndim
from ..core.errors import ShapeError

__all__ = ["apply_response", "invert_response", "ResponseLUT", "identity_response"]


def _as_bcl(response: torch.Tensor, batch: int, channels: int) -> torch.Tensor:
    check_float(response, "response")
    if response.dim() == 2:
        response = response.unsqueeze(0)
    check_ndim(response, 3, "response", "(B, C, L) or (C, L)")
    b, c, n_levels = response.shape
    if b not in (1, batch) or c not in (1, channels) or n_levels < 2:
        raise ShapeError(
            f"response: expected (B, C, L) with B in (1, {batch}), C in (1, {channels}) and L >= 2 "
            f"to match values of batch {batch} with {channels} channels, got {tuple(response.shape)}"
        )
    return response.expand(batch, channels, n_levels)


def _flatten_bc(x: torch.Tensor) -> tuple[torch.Tensor, tuple[int, ...], int, int]:
    """(B, [N,] C, H, W) -> (B, C, M) plus what is needed to undo it."""
    if x.dim() == 5:
        b, n, c, h, w = x.shape
        flat = x.permute(0, 2, 1, 3, 4).reshape(b, c, n * h * w)
    elif x.dim() == 4:
        b, c, h, w = x.shape
        flat = x.reshape(b, c, h * w)
    else:
        raise ShapeError(f"values: expected (B, N, C, H, W) or (B, C, H, W), got shape {tuple(x.shape)}")
    return flat, tuple(x.shape), b, c


def _unflatten_bc(flat: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    if len(shape) == 5:
        b, n, c, h, w = shape
        return flat.reshape(b, c, n, h, w).permute(0, 2, 1, 3, 4)
    return flat.reshape(shape)


def apply_response(response: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Map pixel values through an inverse response: ``g(Z)`` by linear interpolation between LUT levels.

    ``(B, C, L), (B, N, C, H, W) -> (B, N, C, H, W)`` (or ``(B, C, H, W)`` in and out). Differentiable in both the
    LUT and the values (piecewise linear). Values are clamped to [0, 1]; 8-bit values ``k / 255`` with ``L = 256``
    hit LUT entries exactly.

    Args:
        response: inverse response LUT ``(B, C, L)`` or ``(C, L)``; B and C may be 1 (broadcast).
        values: pixel values in [0, 1].

    Returns:
        linear values, same shape and dtype as ``values``.

    Example:
        >>> g = torch.linspace(0, 1, 256).pow(2.2).expand(3, 256)
        >>> z = torch.full((1, 2, 3, 4, 4), 0.5)
        >>> apply_response(g, z).shape
        torch.Size([1, 2, 3, 4, 4])
    """
    flat, shape, b, c = _flatten_bc(values)
    lut = _as_bcl(response, b, c).to(values.dtype)
    n_levels = lut.shape[-1]
    pos = flat.clamp(0.0, 1.0) * (n_levels - 1)
    lo = pos.detach().floor().clamp(0, n_levels - 2)
    frac = pos - lo
    lo_i = lo.long()
    g_lo = torch.gather(lut, 2, lo_i)
    g_hi = torch.gather(lut, 2, lo_i + 1)
    out = g_lo + frac * (g_hi - g_lo)
    return _unflatten_bc(out, shape)


def invert_response(response: torch.Tensor, linear: torch.Tensor) -> torch.Tensor:
    """Map linear values back to pixel values: ``g^{-1}(X)`` for a monotone increasing LUT.

    ``(B, C, L), (B, N, C, H, W) -> (B, N, C, H, W)`` (or ``(B, C, H, W)``). Piecewise-linear inverse of
    :func:`apply_response`; values beyond ``g(0)`` / ``g(1)`` clip to 0 / 1. Differentiable in ``linear``.
    """
    flat, shape, b, c = _flatten_bc(linear)
    lut = _as_bcl(response, b, c).to(linear.dtype).contiguous()
    n_levels = lut.shape[-1]
    # searchsorted needs a non-decreasing LUT; make it so (cummax) without changing a monotone one.
    lut = torch.cummax(lut, dim=-1).values
    idx = torch.searchsorted(lut, flat.detach().contiguous(), right=True).clamp(1, n_levels - 1)
    g_lo = torch.gather(lut, 2, idx - 1)
    g_hi = torch.gather(lut, 2, idx)
    span = g_hi - g_lo
    ok = span > torch.finfo(lut.dtype).tiny
    frac = torch.where(ok, (flat - g_lo) / torch.where(ok, span, torch.ones_like(span)), torch.zeros_like(span))
    z = ((idx - 1).to(flat.dtype) + frac.clamp(0.0, 1.0)) / (n_levels - 1)
    z = torch.where(flat <= lut[..., :1], torch.zeros_like(z), z)
    z = torch.where(flat >= lut[..., -1:], torch.ones_like(z), z)
    return _unflatten_bc(z, shape)


def identity_response(channels: int = 3, levels: int = 256, *, dtype: torch.dtype = torch.float32,
                      device: torch.device | str | None = None) -> torch.Tensor:
    """Linear response ``g(z) = z`` as a ``(1, C, L)`` LUT (for linear data such as RAW)."""
    return torch.linspace(0, 1, levels, dtype=dtype, device=device).expand(1, channels, levels).clone()


class ResponseLUT:
    """Convenience wrapper around a ``(B, C, L)`` inverse response tensor.

    Example:
        >>> lut = ResponseLUT(torch.linspace(0, 1, 256).pow(2.2).expand(1, 3, 256))
        >>> z = torch.rand(1, 3, 8, 8)
        >>> torch.allclose(lut.inverse(lut.apply(z)), z, atol=1e-3)
        True
    """

    def __init__(self, lut: torch.Tensor) -> None:
        check_float(lut, "lut")
        if lut.dim() == 2:
            lut = lut.unsqueeze(0)
        check_ndim(lut, 3, "lut", "(B, C, L) or (C, L)")
        self.lut = lut

    @property
    def levels(self) -> int:
        return self.lut.shape[-1]

    def apply(self, values: torch.Tensor) -> torch.Tensor:
        """``g(Z)``: see :func:`apply_response`."""
        return apply_response(self.lut, values)

    def inverse(self, linear: torch.Tensor) -> torch.Tensor:
        """``g^{-1}(X)``: see :func:`invert_response`."""
        return invert_response(self.lut, linear)

    def log(self) -> torch.Tensor:
        """``log g`` (Debevec's curve), with zeros floored at the dtype's tiny."""
        return torch.log(self.lut.clamp_min(torch.finfo(self.lut.dtype).tiny))

    def normalized(self, at: float = 0.5) -> "ResponseLUT":
        """Scale each channel so ``g(at) = 1`` (OpenCV's convention is mid-grey)."""
        z = torch.full(self.lut.shape[:2] + (1, 1), float(at), dtype=self.lut.dtype, device=self.lut.device)
        ref = apply_response(self.lut, z).reshape(self.lut.shape[0], self.lut.shape[1], 1)
        return ResponseLUT(self.lut / ref.clamp_min(torch.finfo(self.lut.dtype).tiny))

    def to(self, *args, **kwargs) -> "ResponseLUT":
        return ResponseLUT(self.lut.to(*args, **kwargs))

    def __repr__(self) -> str:
        return f"ResponseLUT(shape={tuple(self.lut.shape)}, dtype={self.lut.dtype})"
