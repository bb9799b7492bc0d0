"""Forward-backward flow consistency masks of a stack (the ``flow.consistency`` op).

For every frame n the reverse flow (reference -> frame n, on frame n's grid) is computed with the same Zimmer et al.
solver as the forward flow, and a pixel q of frame n is consistent when the round trip returns to it:
``|w_b(q) + w_f(q + w_b(q))|^2 <= alpha1 (|w_b|^2 + |w_f~|^2) + alpha2`` (Sundaram et al. 2010, see
:func:`~torchhdr.flow.utils.forward_backward_consistency`). The masks live in the frames' own grids, as the masks
that :func:`~torchhdr.merge.flow.merge_flow` warps with its frames: occluded and mismatched pixels of frame n drop
out of the merge. The reference frame is all True.
"""

from __future__ import annotations

import torch

from ..core.checks import (
    check_float,
    check_int,
    check_positive,
    check_same_device,
    check_stack,
    check_tensor,
)
from ..core.errors import ShapeError
from ..core.numerics import codes_to_float
from ..core.registry import HDROp, register_op
from .utils import forward_backward_consistency
from .zimmer import _check_args, _flow_pairs, _resolve_reference

__all__ = ["FlowConsistency", "flow_consistency"]


def flow_consistency(
    images: torch.Tensor,
    flow: torch.Tensor,
    *,
    reference: int | None = None,
    alpha1: float = 0.01,
    alpha2: float = 0.5,
    pyramid_factor: float = 0.75,
    min_size: int = 16,
    max_levels: int | None = None,
    warps: int = 3,
    fixed_point_iterations: int = 2,
    sor_iterations: int = 6,
    alpha: float = 2.0,
    gamma: float = 0.0,
    epsilon: float = 0.001,
    zeta: float = 0.002,
    omega: float = 1.8,
    presmooth: float = 0.5,
    clip: float = 0.01,
    median: int = 0,
    normalise: bool = True,
    compile: bool = False,
    nl_median: int = 5,
    nl_dilation: int = 2,
    nl_sigma_space: float = 4.0,
    nl_sigma_color: float = 0.025,
    nl_occlusion: bool = True,
    nl_last_warp: bool = True,
    select_iterations: int = 0,
    select_levels: int = 4,
    select_radii: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 96),
    select_refine: int = 1,
    fill_threshold: float = 0.0,
) -> torch.Tensor:
    """Masks of the frame pixels whose flow to the reference is undone by the reverse flow.

    ``(B, N, C, H, W), (B, N, 2, H, W) -> (B, N, 1, H, W)`` bool, True = consistent, in each frame's own grid (the
    reference frame: all True). Costs one more flow solve per frame (the reverse flows, all ``B (N - 1)`` pairs in
    one batch).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1], or uint8 codes ``z = 255 x`` (8-bit frames as read:
            taken as the float32 frames ``z / 255``, the same result).
        flow: backward flows to the reference ``(B, N, 2, H, W)`` (:func:`~torchhdr.flow.flow_to_reference`).
        reference: reference frame index; None = middle frame ``N // 2``.
        alpha1, alpha2: relative (>= 0) and absolute (>= 0, squared pixels) tolerances of the round trip.
        pyramid_factor, min_size, max_levels, warps, fixed_point_iterations, sor_iterations, alpha, gamma, epsilon,
            zeta, omega, presmooth, clip, median, normalise, compile, nl_median, nl_dilation, nl_sigma_space,
            nl_sigma_color, nl_occlusion, nl_last_warp,
            select_iterations, select_levels, select_radii, select_refine, fill_threshold: of the reverse flow
            solve, as
            :func:`~torchhdr.flow.flow_gradient_constancy` (use the forward flow's values).

    Returns:
        bool masks ``(B, N, 1, H, W)``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack or flow. ConfigError: bad argument. DeviceError: mixed
        devices.

    References:
        N. Sundaram, T. Brox, K. Keutzer, ECCV 2010 (the test); S. B. Kang et al., SIGGRAPH 2003 and seed 003
        section 6.1.2 (inconsistent flow is not merged).

    Example:
        >>> from torchhdr.flow import flow_to_reference
        >>> stack = torch.rand(1, 3, 1, 24, 24, generator=torch.Generator().manual_seed(0))
        >>> flow = flow_to_reference(stack, warps=1, sor_iterations=2)
        >>> flow_consistency(stack, flow, warps=1, sor_iterations=2).shape
        torch.Size([1, 3, 1, 24, 24])
    """
    cfg = _check_args(pyramid_factor, min_size, max_levels, warps, fixed_point_iterations, sor_iterations, alpha,
                      gamma, epsilon, zeta, omega, presmooth, clip, median, normalise, compile, nl_median, nl_dilation,
                      nl_sigma_space, nl_sigma_color, nl_occlusion, nl_last_warp,
                      select_iterations, select_levels, select_radii, select_refine, fill_threshold)
    check_positive(alpha1, "alpha1", allow_zero=True)
    check_positive(alpha2, "alpha2", allow_zero=True)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    check_stack(images)
    b, n, c, h, w = images.shape
    check_tensor(flow, "flow")
    check_float(flow, "flow")
    if tuple(flow.shape) != (b, n, 2, h, w):
        raise ShapeError(f"flow: expected (B, N, 2, H, W) = ({b}, {n}, 2, {h}, {w}), got {tuple(flow.shape)}")
    check_same_device("images", images, "flow", flow)
    ref = _resolve_reference(reference, n)
    out = torch.ones(b, n, 1, h, w, dtype=torch.bool, device=images.device)
    others = [k for k in range(n) if k != ref]
    if not others or b == 0 or h * w == 0:
        return out
    frames = images[:, others].reshape(b * len(others), c, h, w)
    refs = images[:, ref : ref + 1].expand(b, len(others), c, h, w).reshape(b * len(others), c, h, w)
    reverse = _flow_pairs(refs, frames, cfg)  # frame(q) ~ ref(q + w_b(q)), on the frames' grids
    forward = flow[:, others].reshape(b * len(others), 2, h, w).to(reverse.dtype)
    ok = forward_backward_consistency(reverse, forward, alpha1=alpha1, alpha2=alpha2)
    out[:, others] = ok.reshape(b, len(others), 1, h, w)
    return out


@register_op(
    "flow.consistency",
    inputs=("images", "flow"),
    outputs=("mask",),
    function=flow_consistency,
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class FlowConsistency(HDROp):
    """Forward-backward consistency masks of the flows of a stack (module form of :func:`flow_consistency`).

    ``forward(images (B, N, C, H, W), flow (B, N, 2, H, W)) -> mask (B, N, 1, H, W)``; in a pipeline the mask is
    written to ``mask`` and read by ``merge.flow``.

    Example:
        >>> FlowConsistency(warps=1).get_config()["alpha2"]
        0.5
    """

    def __init__(self, *, reference: int | None = None, alpha1: float = 0.01, alpha2: float = 0.5,
                 pyramid_factor: float = 0.75, min_size: int = 16, max_levels: int | None = None, warps: int = 3,
                 fixed_point_iterations: int = 2, sor_iterations: int = 6, alpha: float = 2.0, gamma: float = 0.0,
                 epsilon: float = 0.001, zeta: float = 0.002, omega: float = 1.8, presmooth: float = 0.5,
                 clip: float = 0.01, median: int = 0, normalise: bool = True, compile: bool = False,
                 nl_median: int = 5, nl_dilation: int = 2, nl_sigma_space: float = 4.0, nl_sigma_color: float = 0.025,
                 nl_occlusion: bool = True, nl_last_warp: bool = True, select_iterations: int = 0,
                 select_levels: int = 4, select_radii: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 96),
                 select_refine: int = 1, fill_threshold: float = 0.0) -> None:
        super().__init__()
        if reference is not None:
            check_int(reference, "reference")
        _check_args(pyramid_factor, min_size, max_levels, warps, fixed_point_iterations, sor_iterations, alpha,
                    gamma, epsilon, zeta, omega, presmooth, clip, median, normalise, compile, nl_median, nl_dilation,
                    nl_sigma_space, nl_sigma_color, nl_occlusion, nl_last_warp,
                    select_iterations, select_levels, select_radii, select_refine, fill_threshold)
        check_positive(alpha1, "alpha1", allow_zero=True)
        check_positive(alpha2, "alpha2", allow_zero=True)
        self._store_config(reference=reference, alpha1=alpha1, alpha2=alpha2, pyramid_factor=pyramid_factor,
                           min_size=min_size, max_levels=max_levels, warps=warps,
                           fixed_point_iterations=fixed_point_iterations, sor_iterations=sor_iterations,
                           alpha=alpha, gamma=gamma, epsilon=epsilon, zeta=zeta, omega=omega, presmooth=presmooth,
                           clip=clip, median=median, normalise=normalise, compile=compile, nl_median=nl_median,
                           nl_dilation=nl_dilation, nl_sigma_space=nl_sigma_space, nl_sigma_color=nl_sigma_color,
                           nl_occlusion=nl_occlusion, nl_last_warp=nl_last_warp, select_iterations=select_iterations,
                           select_levels=select_levels, select_radii=select_radii,
                           select_refine=select_refine, fill_threshold=fill_threshold)

    def forward(self, images: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
        return flow_consistency(images, flow, **self.get_config())
