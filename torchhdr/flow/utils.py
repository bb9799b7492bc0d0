"""Flow helpers: forward-backward consistency, Middlebury colour-wheel visualisation, per-pixel end-point error.

Flows follow DESIGN.md section 2: ``(B, 2, H, W)`` backward flows ``(dx, dy)`` in pixels, ``out(p) = src(p + w(p))``.
"""

from __future__ import annotations

import math

import torch

from ..align.warp import warp_flow
from ..core.checks import (
    check_float,
    check_positive,
    check_same_device,
    check_values,
)
from ..core.errors import ShapeError

__all__ = ["color_wheel", "endpoint_error", "flow_to_color", "forward_backward_consistency"]


def _check_flow(flow: torch.Tensor, name: str) -> None:
    check_float(flow, name)
    if flow.dim() != 4 or flow.shape[1] != 2:
        raise ShapeError(f"{name}: expected a flow (B, 2, H, W) of (dx, dy), got shape {tuple(flow.shape)}")
    check_values(flow, name)


def forward_backward_consistency(
    flow_fw: torch.Tensor, flow_bw: torch.Tensor, *, alpha1: float = 0.01, alpha2: float = 0.5
) -> torch.Tensor:
    """Mask of pixels whose forward flow is undone by the backward flow (Sundaram et al. 2010).

    ``(B, 2, H, W), (B, 2, H, W) -> (B, 1, H, W)`` bool. ``flow_fw`` lives on the reference grid
    (``ref(p) ~ src(p + w_f(p))``), ``flow_bw`` on the source grid (``src(q) ~ ref(q + w_b(q))``). With
    ``w_b~(p) = w_b(p + w_f(p))`` (bilinear), a pixel is consistent when it maps inside the source and
    ``|w_f + w_b~|^2 <= alpha1 (|w_f|^2 + |w_b~|^2) + alpha2``; occluded and mismatched pixels fail.

    Args:
        flow_fw: flow from the reference to the source ``(B, 2, H, W)``.
        flow_bw: flow from the source to the reference, same shape.
        alpha1: relative tolerance (>= 0).
        alpha2: absolute tolerance in squared pixels (>= 0).

    Returns:
        bool mask ``(B, 1, H, W)``, True = consistent (e.g. unoccluded).

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad flows. DeviceError: mixed devices. ConfigError: bad tolerances.

    References:
        N. Sundaram, T. Brox and K. Keutzer, "Dense point trajectories by GPU-accelerated large displacement optical
        flow", ECCV 2010 (the consistency test).

    Example:
        >>> fw = torch.zeros(1, 2, 4, 5); fw[:, 0] = 1.0
        >>> bw = -fw
        >>> forward_backward_consistency(fw, bw)[0, 0, 0].tolist()
        [True, True, True, True, False]
    """
    _check_flow(flow_fw, "flow_fw")
    _check_flow(flow_bw, "flow_bw")
    if flow_fw.shape != flow_bw.shape:
        raise ShapeError(f"flow_fw, flow_bw: expected one shape, got {tuple(flow_fw.shape)} and {tuple(flow_bw.shape)}")
    check_same_device("flow_fw", flow_fw, "flow_bw", flow_bw)
    a1 = check_positive(alpha1, "alpha1", allow_zero=True)
    a2 = check_positive(alpha2, "alpha2", allow_zero=True)
    bw, inside = warp_flow(flow_bw, flow_fw)
    err = (flow_fw + bw).pow(2).sum(1, keepdim=True)
    bound = a1 * (flow_fw.pow(2).sum(1, keepdim=True) + bw.pow(2).sum(1, keepdim=True)) + a2
    return inside & (err <= bound)


#: Middlebury colour-wheel segment lengths (Baker et al. 2011): red-yellow, yellow-green, green-cyan, cyan-blue,
#: blue-magenta, magenta-red.
_SEGMENTS = (15, 6, 4, 11, 13, 6)


def color_wheel(*, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None) -> torch.Tensor:
    """The 55-entry Middlebury colour wheel ``(55, 3)`` RGB in [0, 1] (hue ramps RY 15, YG 6, GC 4, CB 11, BM 13, MR 6).

    Example:
        >>> w = color_wheel()
        >>> w.shape, w[0].tolist()
        (torch.Size([55, 3]), [1.0, 0.0, 0.0])
    """
    # (from, to) RGB corners of the six ramps
    corners = [(1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 1, 1), (0, 0, 1), (1, 0, 1), (1, 0, 0)]
    rows = []
    for k, n in enumerate(_SEGMENTS):
        t = torch.arange(n, dtype=torch.float64) / n
        c0 = torch.tensor(corners[k], dtype=torch.float64)
        c1 = torch.tensor(corners[k + 1], dtype=torch.float64)
        rows.append(c0 + t[:, None] * (c1 - c0))
    return torch.cat(rows).to(dtype=dtype, device=device)


def flow_to_color(flow: torch.Tensor, *, max_flow: float | None = None) -> torch.Tensor:
    """Colour-code a flow field (Middlebury style, Baker et al. 2011): hue = direction, saturation = magnitude.

    ``(B, 2, H, W) -> (B, 3, H, W)`` RGB in [0, 1]. The magnitude is divided by ``max_flow`` (default: the largest
    magnitude of each image); the direction ``atan2(-dy, -dx)`` picks a colour on the 55-entry wheel (linear
    interpolation between entries); zero flow is white, radius 1 the full wheel colour, beyond 1 the colour is
    dimmed to 75 %. Non-finite flow is shown black.

    Args:
        flow: ``(B, 2, H, W)`` (dx, dy) in pixels.
        max_flow: normalising magnitude in pixels (> 0), or None for per-image normalisation.

    Returns:
        RGB image ``(B, 3, H, W)`` in [0, 1], dtype of ``flow`` (float32 for half precision).

    Raises:
        ShapeError / DTypeError: not a float ``(B, 2, H, W)``. ConfigError: bad ``max_flow``.

    References:
        S. Baker, D. Scharstein, J. P. Lewis, S. Roth, M. J. Black and R. Szeliski, "A database and evaluation
        methodology for optical flow", IJCV 92(1), 2011 (colour coding).

    Example:
        >>> f = torch.zeros(1, 2, 2, 2); f[0, 0, 0, 0] = 1.0
        >>> rgb = flow_to_color(f)
        >>> rgb.shape, rgb[0, :, 1, 1].tolist()
        (torch.Size([1, 3, 2, 2]), [1.0, 1.0, 1.0])
    """
    check_float(flow, "flow")
    if flow.dim() != 4 or flow.shape[1] != 2:
        raise ShapeError(f"flow: expected a flow (B, 2, H, W) of (dx, dy), got shape {tuple(flow.shape)}")
    if max_flow is not None:
        max_flow = check_positive(max_flow, "max_flow")
    work = torch.float64 if flow.dtype == torch.float64 else torch.float32
    f = flow.to(work)
    finite = torch.isfinite(f).all(dim=1, keepdim=True)
    f = torch.where(finite, f, torch.zeros_like(f))
    u, v = f[:, :1], f[:, 1:]
    rad = torch.sqrt(u * u + v * v)
    if max_flow is None:
        scale = rad.flatten(1).amax(dim=1).clamp(min=torch.finfo(work).eps).reshape(-1, 1, 1, 1)
    else:
        scale = torch.tensor(max_flow, dtype=work, device=flow.device)
    rad = rad / scale
    wheel = color_wheel(dtype=work, device=flow.device)  # (K, 3)
    k = wheel.shape[0]
    angle = torch.atan2(-v, -u) / math.pi  # [-1, 1]
    fk = (angle + 1.0) / 2.0 * (k - 1)
    k0 = fk.floor().long().clamp(0, k - 1)
    k1 = (k0 + 1) % k
    frac = (fk - k0.to(work)).unsqueeze(-1)  # (B, 1, H, W, 1)
    col = (1 - frac) * wheel[k0] + frac * wheel[k1]  # (B, 1, H, W, 3)
    col = col.squeeze(1).permute(0, 3, 1, 2)  # (B, 3, H, W)
    inside = rad <= 1.0
    col = torch.where(inside, 1.0 - rad * (1.0 - col), col * 0.75)
    col = torch.where(finite, col, torch.zeros_like(col))
    out_dtype = flow.dtype if flow.dtype in (torch.float32, torch.float64) else torch.float32
    return col.clamp(0.0, 1.0).to(out_dtype)


def endpoint_error(flow: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """Per-pixel end-point error ``sqrt((u - u*)^2 + (v - v*)^2)`` in pixels.

    ``(B, 2, H, W), (B, 2, H, W) -> (B, 1, H, W)``; NaN where the truth is not finite. The mean over chosen pixels
    is :func:`torchhdr.metrics.flow_epe` (re-exported as ``torchhdr.flow.flow_epe``).

    Raises:
        ShapeError / DTypeError: not two float flows of one shape. DeviceError: mixed devices.

    Example:
        >>> endpoint_error(torch.zeros(1, 2, 1, 1), torch.tensor([3.0, 4.0]).reshape(1, 2, 1, 1)).flatten().tolist()
        [5.0]
    """
    check_float(flow, "flow")
    check_float(truth, "truth")
    if flow.dim() != 4 or flow.shape[1] != 2 or flow.shape != truth.shape:
        raise ShapeError(f"flow, truth: expected two flows (B, 2, H, W) of one shape, got {tuple(flow.shape)} and "
                         f"{tuple(truth.shape)}")
    check_same_device("flow", flow, "truth", truth)
    d = flow - truth.to(flow.dtype)
    return torch.sqrt((d * d).sum(dim=1, keepdim=True))
