"""Flow-compensated, consistency-weighted radiance merge (Kang et al. 2003 HDR stitching; seed 003 section 6.1.2).

Every frame is warped to the reference by its dense flow (backward, bilinear, with the valid mask), then merged with
weights that combine the usual per-value weighting ``f_W`` with Kang's consistency weight ``f_M``: pixels where the
warped frame disagrees with the reference (a ghost: the flow failed, an occlusion, a moving object) get weight 0.

How disagreement is measured. Each warped frame is re-exposed to the reference exposure through the response,
``q_n = g^{-1}(clamp(g(Z~_n) t_ref / t_n))`` (which reproduces the reference's clipping), and compared with the
reference value: ``d_n = max_c |q_n - Z_ref|`` in reference levels, ``f_M(d) = 2 (d / s)^3 - 3 (d / s)^2 + 1`` for
``d < s = sigma_max`` and 0 beyond (seed 003, the smooth falloff of Kang et al.). Kang et al. set ``s`` to 16 grey
levels of the longest exposure and compare radiances; comparing in the reference's levels makes one tolerance mean
the same for every frame and gives the right one-sided test where the reference is clipped:

* where the reference is well exposed, ``d_n`` is the prediction error of frame n: a ghost is rejected;
* where the reference is saturated (or black) the flow is not observable, and the reference only bounds the
  radiance from below (above). A warped frame is *consistent* there when it would also have saturated (blackened)
  the reference (``q_n`` clips as well, ``d_n = 0``): e.g. a dark object that moved into the region is rejected.
  Among the consistent frames, ``fill="best"`` takes the single best exposed one (highest ``f_W f_M``; no blending
  of two frames whose flows disagree, as Kang et al. use one neighbour), ``fill="blend"`` averages them;
* where no frame is consistent (or usable), the reference value ``g(Z_ref) / t_ref`` is kept (the bound itself,
  never a ghost or a hole) and ``valid`` is False.

An optional ``mask`` (e.g. the valid mask of a previous shift warp, or a forward-backward flow consistency mask) is
warped with the frame and removes pixels as well. With ``flow=None`` the frames are used as they are (a rejection
merge without motion compensation).
"""

from __future__ import annotations

import torch

from ..calibration.response import invert_response
from ..core.checks import (
    check_choice,
    check_finite,
    check_float,
    check_int,
    check_positive,
    check_same_device,
    check_tensor,
)
from ..core.errors import ConfigError, ShapeError
from ..core.numerics import accum_dtype
from ..core.registry import HDROp, register_op
from ..imf.reexpose import _resolve_reference
from ..core.numerics import codes_to_float
from ._engine import check_merge_inputs
from .weights import MERGE_WEIGHTS, merge_weights, response_at, weight_floor

__all__ = ["FLOW_FILLS", "MergeFlow", "consistency_weight", "merge_flow"]

#: how consistent frames fill the pixels where the reference is clipped (see the module docstring)
FLOW_FILLS = ("best", "blend")
#: estimators: the linear weighted average of radiances (Kang et al.) or Debevec's log-domain average
_ESTIMATORS = ("linear", "log")


def consistency_weight(difference: torch.Tensor, sigma_max: float) -> torch.Tensor:
    """Kang et al.'s consistency weight ``f_M(d) = 2 (d/s)^3 - 3 (d/s)^2 + 1`` for ``d < s``, else 0.

    Any shape -> same shape, in [0, 1]; 1 at ``d = 0``, smooth, 0 from ``d = s`` on.

    Args:
        difference: absolute differences ``d >= 0``.
        sigma_max: ``s > 0``, in the units of ``difference``.

    References:
        S. B. Kang, M. Uyttendaele, S. Winder, R. Szeliski, "High dynamic range video", SIGGRAPH 2003;
        seed 003 section 6.1.2.

    Example:
        >>> consistency_weight(torch.tensor([0.0, 0.5, 1.0, 2.0]), 1.0).tolist()
        [1.0, 0.5, 0.0, 0.0]
    """
    s = check_positive(sigma_max, "sigma_max")
    r = (difference / s).clamp(0.0, 1.0)
    return 1.0 + r * r * (2.0 * r - 3.0)


def _check_args(reference, weights, sigma_max, fill, estimator) -> None:
    if reference is not None:
        check_int(reference, "reference")
    check_choice(weights, "weights", MERGE_WEIGHTS)
    if weights in ("granados", "tsin", "kirk_andersen"):
        raise ConfigError(f"weights={weights!r}: merge.flow takes weightings without noise parameters; got a "
                          "noise-model weighting (use merge.debevec / merge.linear for those)")
    check_positive(sigma_max, "sigma_max")
    check_choice(fill, "fill", FLOW_FILLS)
    check_choice(estimator, "estimator", _ESTIMATORS)


def merge_flow(
    images: torch.Tensor,
    exposure: torch.Tensor,
    response: torch.Tensor,
    flow: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
    *,
    reference: int | None = None,
    weights: str = "hat",
    sigma_max: float = 16.0 / 255.0,
    fill: str = "best",
    estimator: str = "linear",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Deghosting merge: warp every frame to the reference by its flow and down-weight inconsistent pixels.

    ``(B, N, C, H, W), (B, N), (B, C, L)[, flow (B, N, 2, H, W)][, mask] -> (B, C, H, W), (B, 1, H, W)``.
    Per pixel and channel ``E = sum_n W_n E_n / sum_n W_n`` with ``E_n = g(Z~_n) / t_n`` of the warped frames
    ``Z~_n(p) = Z_n(p + flow_n(p))`` and ``W_n = f_W(Z~_n) f_M(d_n) [valid_n]``; the reference has ``f_M = 1``.
    See the module docstring for ``d_n``, the clipped-reference rule and the fallback.

    Args:
        images: LDR stack ``(B, N, C, H, W)`` in [0, 1], or uint8 codes ``z = 255 x`` (converted to ``z / 255``).
        exposure: exposure times ``(B, N)``, > 0.
        response: inverse response LUT ``(B, C, L)`` or ``(C, L)``, >= 0, monotone.
        flow: backward flows to the reference ``(B, N, 2, H, W)`` (``flow.gradient_constancy``) or None (no
            warp). The reference's flow is ignored (the reference is used as it is).
        mask: optional bool valid mask ``(B, N, 1 or C, H, W)`` or ``(B, 1, H, W)`` in the frames' own grids
            (warped with them, nearest).
        reference: reference frame index (negative counts from the end); None = middle frame ``N // 2``. Must
            be the frame the flows map to.
        weights: value weighting ``f_W`` of :data:`~torchhdr.merge.weights.MERGE_WEIGHTS` (not the noise-model
            ones): ``"hat"`` (default), ``"mitsunaga_nayar"`` (Kang et al.'s choice), ``"broad_hat"``, ...
        sigma_max: consistency tolerance ``s`` in reference pixel values (> 0; default 16 / 255).
        fill: ``"best"`` or ``"blend"``: how consistent frames fill pixels where the reference is clipped in
            some channel.
        estimator: ``"linear"`` (weighted mean of radiances, Kang et al.) or ``"log"`` (of log radiances).

    Returns:
        ``(radiance, valid)``: radiance ``(B, C, H, W)`` >= 0 (dtype of ``images``), ``valid`` ``(B, 1, H, W)``
        bool, False where some channel kept the reference value for want of a usable consistent frame.

    Raises:
        ShapeError: bad ``images`` / ``flow`` / ``mask`` shapes. DTypeError: images neither float nor uint8,
        non-float flow, non-bool mask. ExposureError: bad exposure. ValueRangeError: NaN / Inf or out-of-range
        values (flow too). ConfigError: bad arguments. DeviceError: mixed devices.

    References:
        S. B. Kang, M. Uyttendaele, S. Winder, R. Szeliski, "High dynamic range video", SIGGRAPH 2003 (HDR
        stitching, ``f_M``, ``f_WM``); seed 003 section 6.1.2; seed 002 section 3.4.3.1 (flow-based deghosting).

    Example:
        >>> g = torch.linspace(0, 1, 256).expand(1, 256)
        >>> z = torch.tensor([0.2, 0.4, 0.8]).view(1, 3, 1, 1, 1).expand(1, 3, 1, 2, 2).clone()
        >>> z[0, 2, 0, 0, 0] = 0.1                    # a ghost in the long frame at one pixel
        >>> rad, valid = merge_flow(z, torch.tensor([[1.0, 2.0, 4.0]]), g)
        >>> torch.allclose(rad, torch.full_like(rad, 0.2)), bool(valid.all())   # the ghost is rejected
        (True, True)
    """
    _check_args(reference, weights, sigma_max, fill, estimator)
    lut, mask = check_merge_inputs(images, exposure, response, mask, weights, "channel")
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n, _, h, w = images.shape
    ref = _resolve_reference(reference, n)
    if flow is not None:
        check_tensor(flow, "flow")
        check_float(flow, "flow")
        if tuple(flow.shape) != (b, n, 2, h, w):
            raise ShapeError(f"flow: expected (B, N, 2, H, W) = ({b}, {n}, 2, {h}, {w}), got {tuple(flow.shape)}")
        check_same_device("images", images, "flow", flow)
        check_finite(flow.detach(), "flow")
    from ..align.warp import (
        warp_flow,  # here, not at import: align imports calibration, which imports merge
    )

    dt = accum_dtype(images.dtype)
    z = images.to(dt)
    valid = torch.ones((b, n, 1, h, w), dtype=torch.bool, device=images.device)
    if mask is not None:
        valid = mask.expand(b, n, mask.shape[2], h, w)
    if flow is not None and n > 1:
        f = flow.to(dt).clone()
        f[:, ref] = 0.0
        z, inside = warp_flow(z, f)
        z = torch.where(inside, z, images.to(dt))  # outside: the frame's own pixel (weight 0 anyway)
        z[:, ref] = images[:, ref].to(dt)
        if mask is not None:
            warped_mask, _ = warp_flow(valid.to(dt), f, mode="nearest")
            valid = warped_mask > 0.5
        valid = valid & inside
    lin, _ = response_at(lut.to(dt), z)  # (B, N, C, H, W)
    t = exposure.to(dt)[:, :, None, None, None]
    t_ref = t[:, ref : ref + 1]
    z_ref = z[:, ref : ref + 1]
    q = invert_response(lut.to(dt), lin * (t_ref / t))  # each frame predicted at the reference exposure
    d = (q - z_ref).abs().amax(dim=2, keepdim=True)  # (B, N, 1, H, W)
    fm = consistency_weight(d, sigma_max)
    fm[:, ref] = 1.0
    base = merge_weights(z, weights=weights, exposure=exposure.to(dt), response=lut.to(dt))
    floor = weight_floor(weights, dt)
    wgt = torch.where(base > floor, base, torch.zeros_like(base)) * fm * valid
    if fill == "best" and n > 1:
        ref_clipped = (~(base[:, ref] > floor)).any(dim=1, keepdim=True)  # (B, 1, H, W)
        others = [k for k in range(n) if k != ref]
        score = wgt[:, others].sum(dim=2)  # (B, N-1, H, W)
        best = score.argmax(dim=1, keepdim=True)  # (B, 1, H, W)
        keep = torch.zeros_like(score, dtype=torch.bool).scatter_(1, best, True)
        keep = keep | ~ref_clipped  # only where the reference is clipped in some channel
        keep_all = torch.ones((b, n, h, w), dtype=torch.bool, device=images.device)
        keep_all[:, others] = keep
        wgt = wgt * keep_all.unsqueeze(2)
    e = lin / t  # (B, N, C, H, W)
    den = wgt.sum(dim=1)
    e_ref = e[:, ref]
    has = den > 0
    safe = torch.where(has, den, torch.ones_like(den))
    if estimator == "linear":
        est = (wgt * e).sum(dim=1) / safe
    else:
        tiny = torch.finfo(dt).tiny
        est = torch.exp((wgt * torch.log(e.clamp_min(tiny))).sum(dim=1) / safe)
    radiance = torch.where(has, est, e_ref).clamp_min(0.0).to(images.dtype)
    return radiance, has.all(dim=1, keepdim=True)


@register_op(
    "merge.flow",
    inputs=("images", "exposure", "response"),
    optional_inputs=("flow", "mask"),
    outputs=("radiance", "mask"),
    function=merge_flow,
    differentiable=True,
    compilable=False,
    deterministic=True,
    codes=True,
)
class MergeFlow(HDROp):
    """Flow-compensated deghosting merge with Kang et al.'s consistency weights (module form of :func:`merge_flow`).

    ``forward(images, exposure, response, flow=None, mask=None) -> (radiance, valid)``; in a pipeline the flow comes
    from ``flow.gradient_constancy`` and ``valid`` is written to ``mask``.

    Example:
        >>> op = MergeFlow(weights="mitsunaga_nayar")
        >>> op.get_config()["sigma_max"] == 16 / 255
        True
    """

    def __init__(self, *, reference: int | None = None, weights: str = "hat", sigma_max: float = 16.0 / 255.0,
                 fill: str = "best", estimator: str = "linear") -> None:
        super().__init__()
        _check_args(reference, weights, sigma_max, fill, estimator)
        self._store_config(reference=reference, weights=weights, sigma_max=float(sigma_max), fill=fill,
                           estimator=estimator)

    def forward(self, images: torch.Tensor, exposure: torch.Tensor, response: torch.Tensor,
                flow: torch.Tensor | None = None, mask: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        return merge_flow(images, exposure, response, flow, mask, **self.get_config())
