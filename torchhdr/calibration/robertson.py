"""Camera response recovery by Robertson, Borman & Stevenson (2003): alternating maximum-likelihood estimation.

The estimator (seed 002, eq. 3.18-3.19) alternates, over ALL pixels ``j`` and exposures ``i`` of a stack and per
channel, between the irradiances for a fixed inverse response ``g``

    E_j = sum_i w(Z_ij) t_i g(Z_ij) / sum_i w(Z_ij) t_i^2                       (eq. 3.18)

and the inverse response for fixed irradiances, the mean of the exposures that produced each level ``m``

    g(m) = (1 / |Omega_m|) sum_{(i, j) in Omega_m} t_i E_j,  Omega_m = {(i, j): Z_ij = m}      (eq. 3.19)

followed by the normalisation ``g(z_mid) = 1`` (``z_mid = L // 2``, OpenCV's convention; a stack and channel
that never produced the mid level is normalised at its observed levels nearest to the middle instead, see
:func:`calibrate_robertson`; the direction of ``g`` does not depend on this gauge). It starts from the
linear response ``g(z_i) = i / (L // 2)`` and stops after ``max_iter`` iterations or as soon as the change
``sum_{c, m} |g_new - g_old| / C`` falls below ``threshold`` (OpenCV's ``CalibrateRobertson`` criterion, evaluated
per stack: a stack that has converged keeps its curve while the others go on).

Vectorisation: the update only depends on the tuple of levels ``(Z_1j, ..., Z_Nj)`` a pixel produced, so the
pixels of each stack and channel are first reduced to their distinct level tuples with multiplicities (sorts);
both half-steps are linear in ``g``, so their composition is a block-diagonal ``(B*C, L, L)`` operator, assembled
once from the level pairs of the tuples by ``N (N + 1) / 2`` weighted ``bincount`` calls; each iteration is then a
small batched mat-vec. This equals iterating over all pixels (in float64, up to round-off), at a cost of
``O(N^2 P / 2)`` once instead of ``O(max_iter N P)``.
"""

from __future__ import annotations

import math

import torch

from ..core.checks import (
    check_choice,
    check_exposure,
    check_frames,
    check_int,
    check_positive,
    check_same_device,
)
from ..core.numerics import codes_to_float
from ..core.errors import ConfigError, ShapeError, ValueRangeError
from ..core.registry import HDROp, register_op
from ..merge.weights import weights_hat
from .debevec import finalize_log_response

__all__ = ["ROBERTSON_WEIGHTS", "CalibrateRobertson", "calibrate_robertson", "robertson_level_weights"]

#: weighting functions of the estimator, see :func:`robertson_level_weights`
ROBERTSON_WEIGHTS = ("gaussian", "hat")


def robertson_level_weights(
    levels: int = 256,
    *,
    weights: str = "gaussian",
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Weight ``w(z)`` of each of the ``L`` levels ``z_i = i / (L - 1)`` used by the Robertson estimator.

    ``-> (L,)``, in [0, 1], 0 at both ends.

    * ``"gaussian"``: the Gaussian-like bell of Robertson et al. as implemented by OpenCV (``RobertsonWeights``):
      with ``x = 4 z - 2`` in [-2, 2], ``w = (exp(4 - x^2) - 1) / (exp(4) - 1)`` (a Gaussian
      ``exp(-x^2)`` shifted and scaled so that ``w(0) = w(1) = 0`` and ``w(1/2) = 1``).
    * ``"hat"``: Debevec & Malik's hat (seed 002, eq. 3.15) on [0, 1] (:func:`torchhdr.merge.weights.weights_hat`).

    Args:
        levels: number of levels ``L`` (>= 3).
        weights: ``"gaussian"`` or ``"hat"``.
        dtype, device: of the result.

    Returns:
        non-negative weights ``(L,)``.

    Raises:
        ConfigError: bad ``levels`` or ``weights``.

    Example:
        >>> [round(v, 4) for v in robertson_level_weights(5).tolist()]
        [0.0, 0.3561, 1.0, 0.3561, 0.0]
    """
    check_int(levels, "levels", minimum=3)
    check_choice(weights, "weights", ROBERTSON_WEIGHTS)
    z = torch.linspace(0.0, 1.0, levels, dtype=torch.float64, device=device)
    if weights == "gaussian":
        x = 4.0 * z - 2.0
        w = (torch.exp(4.0 - x * x) - 1.0) / math.expm1(4.0)
        w = w.clamp_min(0.0)
    else:
        w = weights_hat(z)
    return w.to(dtype)


def calibrate_robertson(
    images: torch.Tensor,
    exposure: torch.Tensor,
    *,
    max_iter: int = 30,
    threshold: float = 0.01,
    levels: int = 256,
    weights: str = "gaussian",
    finalize: bool = True,
) -> torch.Tensor:
    """Recover the inverse camera response of each stack and channel (Robertson, Borman & Stevenson 2003).

    ``(B, N, C, H, W), (B, N) -> (B, C, L)``: linear inverse response ``g`` at levels ``z_i = i / (L - 1)``,
    normalised to ``g(z_mid) = 1``, ``z_mid = (L // 2) / (L - 1)``. Every pixel is used (no sampling).

    Normalisation when the mid level is missing: each stack and channel is calibrated on its own (one stack never
    makes the batch fail). Where the mid level ``L // 2`` was never observed, ``g`` is normalised so that its
    log-linear interpolation between the nearest observed levels ``lo < L // 2 < hi`` (levels some pixel produced
    and of positive weight) equals 1 at the mid level, i.e. ``g(lo)^(1 - a) g(hi)^a = 1`` with
    ``a = (L // 2 - lo) / (hi - lo)``; with observed levels on one side only, ``g`` is 1 at the nearest one. This
    is exactly the interpolation with which ``finalize`` fills the gap, so the finalised curve still has
    ``g(z_mid) = 1``. Since every iteration is linear in ``g`` followed by a scalar normalisation, the gauge only
    scales the curve (and the early-stopping change); stacks that observe the mid level give exactly the result
    they gave before. A stack and channel with no observed level of positive weight (e.g. only 0 and ``L - 1``)
    carries no information about ``g``: that is a ``ValueRangeError`` naming the stack and channel.

    Iterates eq. 3.18 / 3.19 (see the module docstring) from the linear response, at most ``max_iter`` times.
    Early stopping (``threshold > 0``) reads the change back to the host once per iteration (one device sync per
    iteration); ``threshold = 0`` runs exactly ``max_iter`` iterations with no sync. The setup (distinct tuples) also
    reads back to the host. The raw estimate is 0 at levels no pixel produced, meaningless at the clipping levels of
    weight 0 (``g(L - 1)`` collects ``t_i E_j`` of saturated observations and jumps far above the curve) and need not
    be monotone; with ``finalize`` (default) those levels are filled (log-linear interpolation inside, held from the
    nearest estimated level at the ends) and the curve is projected to a positive non-decreasing one by
    :func:`~torchhdr.calibration.debevec.finalize_log_response`. ``finalize=False`` returns the raw estimate, as
    OpenCV does: ``cv2.createCalibrateRobertson()`` = ``max_iter=30, threshold=0.01, weights="gaussian",
    finalize=False`` (preset ``robertson_opencv``; OpenCV's channels are BGR).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``),
            ``N >= 2``; values are quantised to
            ``round(Z (L - 1))``.
        exposure: exposure times ``(B, N)`` in seconds, positive and distinct per stack.
        max_iter: maximum number of iterations (>= 1).
        threshold: stop a stack once ``sum_{c, m} |g_new(m) - g_old(m)| / C < threshold`` (>= 0; 0: never).
        levels: LUT size ``L`` (>= 3); 256 for 8-bit data.
        weights: ``"gaussian"`` (OpenCV) or ``"hat"`` (see :func:`robertson_level_weights`).
        finalize: fill unobserved levels and make the curve non-decreasing (otherwise raw, OpenCV-like).

    Returns:
        inverse response LUT ``(B, C, L)``, dtype and device of ``images`` (computed in float64).

    Raises:
        ShapeError: ``images`` not ``(B, N, C, H, W)`` or ``N < 2``.
        DTypeError: non-float images.
        ValueRangeError: images outside [0, 1] or not finite; a stack / channel with only clipping levels.
        ExposureError: exposure missing, of the wrong shape, not positive or not distinct.
        DeviceError: images and exposure on different devices.
        ConfigError: bad keyword argument.

    References:
        M. A. Robertson, S. Borman and R. L. Stevenson, "Estimation-theoretic approach to dynamic range enhancement
        using multiple exposures", Journal of Electronic Imaging 12(2), 2003; seed 002 (O. Gallo and P. Sen,
        "Stack-Based Algorithms for HDR Capture and Reconstruction"), eq. 3.18-3.19. OpenCV
        ``cv::CalibrateRobertson``.

    Example:
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2, 0, 64).reshape(1, 1, 1, 8, 8).expand(1, 3, 3, 8, 8)
        >>> stack = (scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).sqrt()
        >>> lut = calibrate_robertson(stack, t, levels=32)
        >>> lut.shape, bool((lut.diff(dim=-1) >= 0).all())
        (torch.Size([1, 3, 32]), True)
    """
    _check_args(max_iter, threshold, levels, weights, finalize)
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n, c = images.shape[:3]
    if n < 2:
        raise ShapeError(f"images: expected at least 2 exposures (N >= 2) to calibrate, got shape {tuple(images.shape)}")
    check_exposure(exposure, b, n, distinct=True)
    check_same_device("images", images, "exposure", exposure)
    f64, dev, n_lev = torch.float64, images.device, levels
    bc = b * c
    if bc == 0:
        return images.new_zeros(b, c, n_lev)

    # level index of every observation, as (B*C, P, N) tuples of levels
    idx = (images.to(f64) * (n_lev - 1)).round().long().clamp_(0, n_lev - 1)  # (B, N, C, H, W)
    tup = idx.permute(0, 2, 3, 4, 1).reshape(bc, -1, n)  # (BC, P, N)
    tup, count, group = _distinct_tuples(tup, n_lev)  # (U, N) levels, (U,) multiplicities, (U,) group ids

    t = exposure.to(f64)  # (B, N)
    t_u = t.repeat_interleave(c, dim=0)[group]  # (U, N): exposure times of each tuple's stack
    wl = robertson_level_weights(n_lev, weights=weights, device=dev)  # (L,)
    den = (wl[tup] * t_u.square()).sum(dim=1)  # (U,): sum_i w(Z_i) t_i^2 of eq. 3.18
    ok = den > 0
    inv_den = torch.where(ok, 1.0 / torch.where(ok, den, torch.ones_like(den)), torch.zeros_like(den))
    flat_bins = (group.unsqueeze(1) * n_lev + tup).reshape(-1)  # (U*N,): flat (BC, L) bin of each observation
    n_bins = bc * n_lev
    card = torch.bincount(flat_bins, weights=count.to(f64).repeat_interleave(n), minlength=n_bins)  # |Omega_m|
    seen = card > 0
    inv_card = torch.where(seen, 1.0 / torch.where(seen, card, torch.ones_like(card)), torch.zeros_like(card))
    mid = n_lev // 2
    seen_bc = seen.reshape(b, c, n_lev)
    lo, hi, frac, informative = _mid_gauge(seen_bc & (wl > 0), mid)  # (B, C, 1) x 3, (B, C)
    if not bool(informative.all()):  # host sync (setup): a curve without any data is an error, never NaN
        bad = [(int(i), int(j)) for i, j in (~informative).nonzero().tolist()]
        raise ValueRangeError(
            f"images: expected every stack and channel to hold pixel levels of positive weight (not only the "
            f"clipping levels 0 and {levels - 1}), got none for (stack, channel) {bad}: nothing to calibrate on"
        )
    # Both half-steps are linear in g, so one iteration is g <- normalise(diag(1 / |Omega|) S diag(w) g) with the
    # block-diagonal, symmetric (B*C, L, L) operator  S = sum_u (count_u / den_u) a_u a_u^T,
    # a_u = sum_i t_i e_{z_ui}  (then (S diag(w) g)(m) = sum_{u, i: z_ui = m} count_u t_i E_u numerator of eq. 3.19).
    # S is assembled once from the level pairs (z_ui, z_uk), i <= k (N (N + 1) / 2 weighted bincounts; t_i t_k
    # depends on the stack only), and the iterations are small batched mat-vecs. This equals iterating eq. 3.18 /
    # 3.19 over all pixels, up to float64 round-off.
    tup_t = tup.T.contiguous()  # (N, U): column i contiguous
    base = group * (n_lev * n_lev)  # (U,)
    cnt_den = count.to(f64) * inv_den  # (U,) (0 where every weight vanishes: E_u = 0)
    n_k = bc * n_lev * n_lev
    diag_part = torch.zeros(b, c * n_lev * n_lev, dtype=f64, device=dev)
    off_part = torch.zeros(b, c * n_lev * n_lev, dtype=f64, device=dev)
    for i in range(n):
        row = base + tup_t[i] * n_lev
        for k in range(i, n):
            hist = torch.bincount(row + tup_t[k], weights=cnt_den, minlength=n_k).reshape(b, -1)
            (diag_part if k == i else off_part).add_(hist * (t[:, i : i + 1] * t[:, k : k + 1]))
    off_part = off_part.reshape(b, c, n_lev, n_lev)
    sym = diag_part.reshape(b, c, n_lev, n_lev) + off_part + off_part.transpose(-1, -2)
    kern = sym * wl * inv_card.reshape(b, c, n_lev, 1)  # diag(1 / |Omega|) S diag(w)

    g = (torch.arange(n_lev, dtype=f64, device=dev) / mid).expand(b, c, n_lev).clone()  # OpenCV's start
    active = torch.ones(b, dtype=torch.bool, device=dev)
    for _ in range(max_iter):
        g_new = (kern @ g.unsqueeze(-1)).squeeze(-1)  # eq. 3.18 then 3.19 (0 at unobserved levels)
        g_new = g_new / _gauge_value(g_new, lo, hi, frac)
        diff = (g_new - g).abs().sum(dim=(1, 2)) / c  # (B,)
        g = torch.where(active.reshape(b, 1, 1), g_new, g)
        if threshold > 0:
            active = active & ~(diff < threshold)
            if not bool(active.any()):  # host sync (early stopping)
                break

    if finalize:
        # levels of weight 0 (the clipping levels 0 and L - 1) only collect t_i E_j of clipped observations, which
        # over-estimates g(L - 1) without bound (OpenCV's raw curve jumps there): treat them as unconstrained
        constrained = seen_bc & (g > 0) & (wl > 0)
        log_g = torch.where(constrained, g.clamp_min(torch.finfo(f64).tiny).log(), torch.zeros_like(g))
        g = finalize_log_response(log_g, constrained=constrained)
    return g.to(images.dtype)


def _mid_gauge(observed: torch.Tensor, mid: int):
    """Levels and weight of the normalisation of each ``(B, C)`` curve (see :func:`calibrate_robertson`).

    ``observed``: ``(B, C, L)`` bool. Returns ``lo, hi`` (``(B, C, 1)`` long): the nearest observed levels at or below
    / at or above ``mid`` (both equal to the nearest observed level when one side has none, both ``mid`` when no
    level is observed), ``frac`` (``(B, C, 1)`` float64): interpolation weight of ``hi`` (0 when ``lo == hi``), and
    ``informative`` (``(B, C)`` bool): some level observed.
    """
    n_lev = observed.shape[-1]
    lev = torch.arange(n_lev, device=observed.device).expand_as(observed)
    below = torch.where(observed & (lev <= mid), lev, torch.full_like(lev, -1)).amax(dim=-1, keepdim=True)
    above = torch.where(observed & (lev >= mid), lev, torch.full_like(lev, n_lev)).amin(dim=-1, keepdim=True)
    has_b, has_a = below >= 0, above < n_lev
    mid_t = torch.full_like(below, mid)
    lo = torch.where(has_b, below, torch.where(has_a, above, mid_t))
    hi = torch.where(has_a, above, torch.where(has_b, below, mid_t))
    span = (hi - lo).clamp_min(1).to(torch.float64)
    frac = torch.where(hi > lo, (mid - lo).to(torch.float64) / span, torch.zeros_like(span))
    return lo, hi, frac, observed.any(dim=-1)


def _gauge_value(g: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, frac: torch.Tensor) -> torch.Tensor:
    """``g(lo)^(1 - frac) g(hi)^frac`` per curve, ``(B, C, 1)``; exactly ``g(lo)`` where ``lo == hi``; 1 where it
    vanishes (uninformative curves, rejected before the iterations)."""
    g_lo, g_hi = torch.gather(g, -1, lo), torch.gather(g, -1, hi)
    tiny = torch.finfo(g.dtype).tiny
    geo = torch.exp(torch.lerp(g_lo.clamp_min(tiny).log(), g_hi.clamp_min(tiny).log(), frac))
    val = torch.where(lo == hi, g_lo, geo)
    return torch.where(val > 0, val, torch.ones_like(val))


def _distinct_tuples(tup: torch.Tensor, n_lev: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Reduce ``(G, P, N)`` level tuples to the distinct tuples of each group, with multiplicities.

    Returns ``(U, N)`` tuples, ``(U,)`` int64 counts and ``(U,)`` group ids. The columns are packed into an int64
    key as many at a time as fit; when more remain, the key is replaced by its dense rank (``torch.unique``) and
    packing goes on, so any ``N`` and ``L`` work exactly.
    """
    g_count, p, n = tup.shape
    dev = tup.device
    rows = g_count * p
    group = torch.arange(g_count, device=dev).repeat_interleave(p)  # (G*P,)
    flat = tup.reshape(rows, n)
    key = group
    bound = max(g_count, 1)  # key < bound
    for i in range(n):
        if math.log2(bound) + math.log2(n_lev) >= 62:
            key = torch.unique(key, sorted=True, return_inverse=True)[1]
            bound = rows
        key = key * n_lev + flat[:, i]
        bound *= n_lev
    _, inv, counts = torch.unique(key, sorted=True, return_inverse=True, return_counts=True)
    first = torch.full((counts.shape[0],), rows, dtype=torch.long, device=dev)
    first.scatter_reduce_(0, inv, torch.arange(rows, device=dev), reduce="amin")  # one row of each tuple
    return flat[first], counts, group[first]


def _check_args(max_iter, threshold, levels, weights, finalize) -> None:
    check_int(max_iter, "max_iter", minimum=1)
    check_positive(threshold, "threshold", allow_zero=True)
    check_int(levels, "levels", minimum=3)
    check_choice(weights, "weights", ROBERTSON_WEIGHTS)
    if not isinstance(finalize, bool):
        raise ConfigError(f"finalize: expected a bool, got {type(finalize).__name__} {finalize!r}")


@register_op(
    "calibration.robertson",
    inputs=("images", "exposure"),
    outputs=("response",),
    function=calibrate_robertson,
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class CalibrateRobertson(HDROp):
    """Robertson, Borman & Stevenson (2003) camera response calibration: stack + exposure times -> inverse response.

    ``(B, N, C, H, W), (B, N) -> (B, C, L)``; see :func:`calibrate_robertson` for the arguments.

    Example:
        >>> op = CalibrateRobertson(levels=32)
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2, 0, 64).reshape(1, 1, 1, 8, 8).expand(1, 3, 3, 8, 8)
        >>> op((scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).sqrt(), t).shape
        torch.Size([1, 3, 32])
    """

    def __init__(
        self,
        *,
        max_iter: int = 30,
        threshold: float = 0.01,
        levels: int = 256,
        weights: str = "gaussian",
        finalize: bool = True,
    ) -> None:
        super().__init__()
        _check_args(max_iter, threshold, levels, weights, finalize)
        self._store_config(
            max_iter=max_iter, threshold=float(threshold), levels=levels, weights=weights, finalize=finalize
        )

    def forward(self, images: torch.Tensor, exposure: torch.Tensor) -> torch.Tensor:
        return calibrate_robertson(images, exposure, **self.get_config())
