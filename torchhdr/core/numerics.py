"""Small numerical helpers shared by ops (epsilons from ``torch.finfo``, safe log/div, accumulation dtypes)."""

from __future__ import annotations

import torch

__all__ = ["eps", "tiny", "safe_log", "safe_div", "accum_dtype", "lstsq_scale", "codes_to_float"]


def eps(dtype: torch.dtype) -> float:
    """Machine epsilon of a floating dtype (float32 for non-float dtypes)."""
    return torch.finfo(dtype if dtype.is_floating_point else torch.float32).eps


def tiny(dtype: torch.dtype) -> float:
    """Smallest positive normal number of a floating dtype."""
    return torch.finfo(dtype if dtype.is_floating_point else torch.float32).tiny


def accum_dtype(dtype: torch.dtype) -> torch.dtype:
    """dtype used for internal accumulation: float32 for half types, else the dtype itself."""
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


def safe_log(x: torch.Tensor, floor: float | None = None) -> torch.Tensor:
    """``log(max(x, floor))``; the default floor is ``finfo(dtype).tiny`` so log(0) is finite."""
    return torch.log(x.clamp_min(tiny(x.dtype) if floor is None else floor))


def safe_div(num: torch.Tensor, den: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
    """``num / den`` where ``|den| > tiny``, ``fill`` elsewhere (no NaN/Inf, gradient-safe)."""
    ok = den.abs() > tiny(den.dtype)
    den_safe = torch.where(ok, den, torch.ones_like(den))
    return torch.where(ok, num / den_safe, torch.full_like(num / den_safe, fill))


def lstsq_scale(estimate: torch.Tensor, reference: torch.Tensor, dims: tuple[int, ...] | None = None) -> torch.Tensor:
    """Least-squares factor ``s`` minimising ``||s * estimate - reference||^2`` over ``dims`` (all by default)."""
    if dims is None:
        dims = tuple(range(estimate.dim()))
    num = (estimate * reference).sum(dim=dims, keepdim=True)
    den = (estimate * estimate).sum(dim=dims, keepdim=True)
    return safe_div(num, den, fill=1.0)


def codes_to_float(images: torch.Tensor) -> torch.Tensor:
    """uint8 codes ``z`` (8-bit frames as read) as the float32 frames ``z / 255`` they stand for; any other stack is
    returned unchanged (for ops that take codes by converting them: exactly the float frames' result)."""
    return images.to(torch.float32).div_(255.0) if images.dtype == torch.uint8 else images
