"""Patch-based HDR reconstruction of dynamic scenes (Sen et al. 2012; seed 002 section 3.4.3.2, eq. 3.44-3.45).

The HDR image synthesis equation (seed 002 eq. 3.44) asks for a radiance ``E`` that equals the reference
``g(Z_ref) / t_ref`` where the reference is well exposed (weight ``alpha_ref``, a trapezoid on its pixel values) and
elsewhere draws on the other frames through a multi-source bidirectional similarity (eq. 3.45 extended to several
sources). With auxiliary aligned LDR images ``Z~_1..Z~_N`` (``Z~_ref = Z_ref``) it is minimised by alternating

- stage 1 (search and vote): for every non-reference frame ``k`` the target ``l_k(E) = g^{-1}(E t_k)``
  (the current radiance seen at exposure ``k``, clipped as the camera would) is matched with PatchMatch to all frames
  re-exposed to exposure ``k`` (``g^{-1}(g(Z_j) t_k / t_j)``; pixels whose re-exposure is not informative -- black
  frames brightened, saturated frames darkened -- are masked out of the search), the coherence term; and frame
  ``k`` itself is matched back to the target, the completeness term (every patch of ``Z_k`` should appear in
  ``Z~_k``). Bidirectional voting with weights ``coherence`` / ``completeness`` (0.7 / 0.3 in the paper; the
  default here is coherence only, see :func:`deghost_sen2012`) gives ``Z~_k``.
- stage 2 (:func:`sen2012_merge`): the aligned stack is merged (linear-domain hat-weighted mean of ``g(Z~_n) / t_n``)
  and the reference injected where it is well exposed: ``E = alpha g(Z_ref) / t_ref + (1 - alpha) merge``.

Before the iteration each frame's global translation (camera shake) is removed (:func:`sen2012_translation`);
the merge keeps the radiance within the reference's clipping bounds and the coherence vote is weighted by the
patch distances (Wexler et al.) -- additions to the paper, see :func:`deghost_sen2012`. The iteration runs
coarse to fine over a pyramid (:func:`sen2012_scales`: geometric sizes down to ``min_size`` on the short side), the
nearest-neighbour fields and ``E`` upsampled between scales, a limited search window on the coarsest scales and a
number of iterations per scale that decreases from ``iterations_coarse`` to ``iterations_fine``
(:func:`sen2012_iterations`). Every scale is reflect-padded by half a patch so that border pixels have co-located
patches (the search keeps source patches inside their source).

Voting here is a dedicated float32 / float64 implementation of the bidirectional vote of
:func:`torchhdr.patchmatch.vote_bds` (row gathers on pixel-major tensors; same result for the NNFs of
:func:`torchhdr.patchmatch.patchmatch_search`, whose source patches lie inside their source).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ..calibration.response import apply_response, invert_response
from ..core.checks import (
    check_choice,
    check_exposure,
    check_frames,
    check_int,
    check_positive,
    check_probability,
    check_response,
    check_same_device,
    check_tensor,
)
from ..core.numerics import codes_to_float
from ..core.errors import ConfigError, ShapeError
from ..core.registry import HDROp, register_op
from ..patchmatch.search import patchmatch_search, upsample_nnf

__all__ = [
    "DeghostSen2012",
    "alpha_trapezoid",
    "deghost_sen2012",
    "sen2012_iterations",
    "sen2012_merge",
    "sen2012_scales",
    "sen2012_sources",
    "sen2012_translation",
]

SCHEDULES = ("linear", "geometric")
VOTES = ("mean", "weighted", "centre")
#: percentile of the patch distances that sets sigma^2 of the weighted vote (Wexler et al. 2007 use the 75th)
VOTE_PERCENTILE = 0.75
#: values at or below this count as black, at or above ``1 - CLIP_EPS`` as saturated (half an 8-bit level)
CLIP_EPS = 0.5 / 255.0
#: scales of at most this many pixels search with the exact patch distance (the PCA set-up would cost more)
PROJECTION_MIN_PIXELS = 1 << 14


def _work_dtype(dtype: torch.dtype) -> torch.dtype:
    return torch.float64 if dtype == torch.float64 else torch.float32


# ----------------------------------------------------------------------------------------------------- sub-steps


def alpha_trapezoid(z: torch.Tensor, *, low: float = 0.02, high: float = 0.98) -> torch.Tensor:
    """Trapezoid weight of the reference on its pixel values: ``alpha_ref`` of seed 002 eq. 3.44.

    ``alpha(z) = min(z / low, 1, (1 - z) / (1 - high))`` clamped to [0, 1]: 0 for black (``z = 0``) and saturated
    (``z = 1``) values, rising linearly to 1 at ``low``, 1 on ``[low, high]``, falling linearly to 0 at 1. Any shape in
    and out (per value; :func:`deghost_sen2012` takes the minimum over the channels of a pixel).

    Args:
        z: pixel values in [0, 1].
        low: end of the dark ramp, in (0, 1).
        high: start of the bright ramp, in [low, 1).

    Returns:
        weights in [0, 1], same shape and dtype.

    Raises:
        ConfigError: ``low`` / ``high`` outside ``0 < low <= high < 1``.

    References:
        P. Sen et al., "Robust patch-based HDR reconstruction of dynamic scenes", ACM TOG 31(6), 2012; seed 002
        eq. 3.44.

    Example:
        >>> z = torch.tensor([0.0, 0.1, 0.5, 0.95, 1.0])
        >>> [round(v, 6) for v in alpha_trapezoid(z, low=0.2, high=0.9).tolist()]
        [0.0, 0.5, 1.0, 0.5, 0.0]
    """
    low, high = _check_alpha(low, high)
    a = torch.minimum(z / low, (1.0 - z) / (1.0 - high))
    return a.clamp(0.0, 1.0)


def _check_alpha(low: object, high: object) -> tuple[float, float]:
    lo = check_probability(low, "alpha_low")
    hi = check_probability(high, "alpha_high")
    if not (0.0 < lo <= hi < 1.0):
        raise ConfigError(f"alpha_low, alpha_high: expected 0 < alpha_low <= alpha_high < 1, got {low!r}, {high!r}")
    return lo, hi


def sen2012_scales(height: int, width: int, *, scales: int = 10, min_size: int = 35) -> list[tuple[int, int]]:
    """Image sizes of the coarse-to-fine pyramid, coarsest first, finest = ``(height, width)``.

    The short side goes geometrically from ``min_size`` (coarsest) to the image's (finest) over ``scales`` levels
    (the aspect ratio kept); sizes that round to the same value are merged, and an image whose short side is at
    most ``min_size`` gets a single scale.

    Args:
        height, width: finest size (>= 1).
        scales: number of scales (>= 1); Sen et al. use about 10.
        min_size: short side of the coarsest scale (>= 1); about 35 px in Sen et al.

    Returns:
        list of ``(h, w)``, strictly increasing, last ``(height, width)``.

    Raises:
        ConfigError: bad arguments.

    Example:
        >>> sen2012_scales(48, 64, scales=3, min_size=12)
        [(12, 16), (24, 32), (48, 64)]
    """
    height = check_int(height, "height", minimum=1)
    width = check_int(width, "width", minimum=1)
    scales = check_int(scales, "scales", minimum=1)
    min_size = check_int(min_size, "min_size", minimum=1)
    short = min(height, width)
    if scales == 1 or short <= min_size:
        return [(height, width)]
    f = (min_size / short) ** (1.0 / (scales - 1))
    out: list[tuple[int, int]] = []
    for s in range(scales):
        k = f ** (scales - 1 - s)
        size = (max(1, round(height * k)), max(1, round(width * k)))
        if s == scales - 1:
            size = (height, width)
        if not out or (size[0] > out[-1][0] or size[1] > out[-1][1]):
            out.append(size)
    return out


def sen2012_iterations(count: int, *, coarse: int = 50, fine: int = 5, schedule: str = "linear") -> list[int]:
    """Iterations (search-vote-merge steps) of each of ``count`` scales, coarsest first.

    From ``coarse`` at the coarsest to ``fine`` at the finest, interpolated linearly or geometrically and rounded.

    Example:
        >>> sen2012_iterations(4, coarse=50, fine=5)
        [50, 35, 20, 5]
        >>> sen2012_iterations(4, coarse=27, fine=1, schedule="geometric")
        [27, 9, 3, 1]
    """
    count = check_int(count, "count", minimum=1)
    coarse = check_int(coarse, "iterations_coarse", minimum=1)
    fine = check_int(fine, "iterations_fine", minimum=1)
    schedule = check_choice(schedule, "schedule", SCHEDULES)
    if count == 1:
        return [fine]
    out = []
    for s in range(count):
        u = s / (count - 1)
        v = coarse + u * (fine - coarse) if schedule == "linear" else coarse * (fine / coarse) ** u
        out.append(max(1, round(v)))
    return out


def sen2012_sources(images: torch.Tensor, exposure: torch.Tensor, response: torch.Tensor, *, targets: list[int],
                    valid: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Every frame re-exposed to the exposure of each target frame, with the mask of informative pixels.

    ``(B, N, C, H, W), (B, N), (B, C, L) -> sources (B, K, N, C, H, W), mask (B, K, N, 1, H, W)`` for the ``K``
    frames in ``targets``: ``sources[:, k, j] = g^{-1}(g(Z_j) t_k / t_j)`` (``Z_k`` itself, unchanged, for
    ``j = k``). Re-exposure keeps only what frame ``j`` recorded: brightening a black pixel (``t_k > t_j``) or
    darkening a saturated one (``t_k < t_j``) does not give the value frame ``k`` would have seen, so those pixels
    (any channel within half an 8-bit level of 0 resp. 1) are False in ``mask``; brightening a saturated pixel stays
    saturated and darkening a black one stays black, both correct.

    Args:
        images: ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``).
        exposure: ``(B, N)`` > 0.
        response: inverse response ``(B, C, L)`` (already expanded to ``B``, ``C``).
        targets: frame indices ``k``.
        valid: optional precomputed ``(B, N, 2, H, W)`` bool (not black, not saturated) per frame, e.g. a downsampled
            full-resolution mask (channel 0: not black, 1: not saturated).

    Returns:
        ``(sources, mask)``.

    Example:
        >>> g = torch.linspace(0, 1, 256).expand(1, 3, 256)
        >>> z = torch.stack([torch.full((3, 4, 4), 0.2), torch.full((3, 4, 4), 0.8)]).unsqueeze(0)
        >>> src, m = sen2012_sources(z, torch.tensor([[1.0, 4.0]]), g, targets=[0])
        >>> round(float(src[0, 0, 1, 0, 0, 0]), 3), bool(m.all())
        (0.2, True)
    """
    b, n, c, h, w = images.shape
    kk = len(targets)
    tk = exposure[:, targets].to(torch.float64)  # (B, K)
    ratio = (tk[:, :, None] / exposure.to(torch.float64)[:, None, :]).to(images.dtype)  # (B, K, N)
    lin = apply_response(response, images)  # (B, N, C, H, W)
    lin = lin[:, None] * ratio[:, :, :, None, None, None]  # (B, K, N, C, H, W)
    z = invert_response(response, lin.reshape(b, kk * n, c, h, w)).reshape(b, kk, n, c, h, w)
    own = torch.zeros(kk, n, dtype=torch.bool, device=images.device)
    for i, k in enumerate(targets):
        own[i, k] = True
    z = torch.where(own.view(1, kk, n, 1, 1, 1), images[:, None], z)
    if valid is None:
        not_black = (images > CLIP_EPS).all(2, keepdim=True)
        not_sat = (images < 1.0 - CLIP_EPS).all(2, keepdim=True)
    else:
        not_black, not_sat = valid[:, :, 0:1], valid[:, :, 1:2]
    brighter = (ratio > 1).view(b, kk, n, 1, 1, 1)
    darker = (ratio < 1).view(b, kk, n, 1, 1, 1)
    mask = ~((brighter & ~not_black[:, None]) | (darker & ~not_sat[:, None]))
    return z.clamp(0.0, 1.0), mask


def sen2012_translation(images: torch.Tensor, exposure: torch.Tensor, response: torch.Tensor, *,
                        reference: int | None = None, max_shift: int = 8, levels: int | None = None) -> torch.Tensor:
    """Global integer translation of every frame onto the reference (camera shake), robust to moving objects.

    ``(B, N, C, H, W), (B, N), (B, C, L) -> (B, N, 2)`` long ``(dx, dy)`` in the convention of
    :func:`~torchhdr.align.align_mtb`: translating frame ``n`` by its shift (``out(p) = frame(p - s)``,
    :func:`~torchhdr.align.apply_shifts`) realigns it with the reference (0 for the reference). Each frame is
    re-exposed to the reference exposure (:func:`sen2012_sources`) and compared, in grey values, only where both
    are informative (the reference neither black nor saturated, the re-exposure not masked); the cost of a shift is
    the mean truncated absolute difference ``min(|d|, 0.1)`` over those pixels, so that moving objects (a roughly
    constant penalty for every shift) do not pull the estimate. Coarse to fine over a 2x pyramid: exhaustive search
    within ``max_shift`` at the coarsest level, +-3 pixels around the doubled estimate on each finer one (a coarse
    level only sees the shift to about a pixel of its own, and the noise of a brightened short exposure can add one
    more).

    Why (not in the paper): where the reference is saturated or black nothing anchors the patch search to the
    reference grid -- the re-exposed target there is made of the frame itself, so the frame's own unshifted patches
    are a perfect, self-consistent match and a shaken frame is merged where it was captured (misaligned by the
    shake). Removing the global translation first leaves PatchMatch only the scene motion.

    Args:
        images: ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``); exposure ``(B, N)`` seconds;
            response: inverse response ``(B, C, L)`` (or broadcastable, as :func:`deghost_sen2012`).
        reference: reference frame index (negative counts from the end); None = middle frame ``N // 2``.
        max_shift: largest ``|dx|``, ``|dy|`` searched, in pixels (>= 0).
        levels: pyramid levels (None: as many as keep the coarsest short side >= 16 px and its range >= 2 px).

    Returns:
        shifts ``(B, N, 2)`` long.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack. ExposureError: bad exposure times. ConfigError: bad
        arguments.

    Example:
        >>> g = torch.linspace(0, 1, 256).expand(1, 1, 256)
        >>> x = torch.rand(1, 1, 1, 40, 48, generator=torch.Generator().manual_seed(0)) * 0.8 + 0.1
        >>> z = torch.cat([x, torch.roll(x, (2, -3), (3, 4))], 1)  # frame 1 = frame 0 moved by dx=-3, dy=2
        >>> sen2012_translation(z, torch.ones(1, 2), g, reference=0)[0, 1].tolist()  # translate it back
        [3, -2]
    """
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n, c, _, _ = images.shape
    ref = n // 2 if reference is None else check_int(reference, "reference", minimum=-n, maximum=n - 1) % n
    check_tensor(response, "response")
    check_same_device("images", images, "response", response)
    lut = check_response(response, b, c)
    exposure = check_exposure(exposure, b, n)
    check_same_device("images", images, "exposure", exposure)
    if levels is not None:
        check_int(levels, "levels", minimum=0)
    return -_translation(images, exposure, lut, reference=ref, max_shift=max_shift, levels=levels)


def _translation(images: torch.Tensor, exposure: torch.Tensor, response: torch.Tensor, *, reference: int,
                 max_shift: int, levels: int | None) -> torch.Tensor:
    """:func:`sen2012_translation` without checks, as offsets ``d``: frame ``n`` at ``p + d`` matches the
    reference at ``p`` (the sampling offsets of :func:`_shift_frames`; ``d = -shift``)."""
    b, n, _c, h, w = images.shape
    dev = images.device
    out = torch.zeros(b, n, 2, dtype=torch.long, device=dev)
    max_shift = check_int(max_shift, "max_shift", minimum=0)
    others = [k for k in range(n) if k != reference]
    if not others or max_shift == 0 or b == 0:
        return out
    wd = _work_dtype(images.dtype)
    z = images.to(wd)
    src, smask = sen2012_sources(z, exposure.to(wd), response.to(wd), targets=[reference])
    grey = src[:, 0, others].mean(2)  # (B, K, H, W)
    ok = smask[:, 0, others, 0].to(wd)  # (B, K, H, W)
    zr = z[:, reference]
    ref_ok = ((zr > CLIP_EPS).all(1) & (zr < 1.0 - CLIP_EPS).all(1)).to(wd).unsqueeze(1)  # (B, 1, H, W)
    ref = zr.mean(1, keepdim=True)
    if levels is None:
        levels = 0
        while min(h, w) >> (levels + 1) >= 16 and (max_shift >> (levels + 1)) >= 2:
            levels += 1
    pyr = [(ref, ref_ok, grey, ok)]
    for _ in range(levels):
        r0, m0, g0, k0 = pyr[-1]
        pyr.append((F.avg_pool2d(r0, 2), -F.max_pool2d(-m0, 2), F.avg_pool2d(g0, 2), -F.max_pool2d(-k0, 2)))
    kk = len(others)
    est = torch.zeros(b, kk, 2, dtype=torch.long, device=dev)
    for lev in range(levels, -1, -1):
        r0, m0, g0, k0 = pyr[lev]
        if lev == levels:
            rad = -(-max_shift // (1 << levels))
            base = est
        else:
            rad = 3
            base = est * 2
        best = torch.full((b, kk), math.inf, dtype=wd, device=dev)
        best_d = base.clone()
        for dy in range(-rad, rad + 1):
            for dx in range(-rad, rad + 1):
                d = base + torch.tensor([dx, dy], device=dev)
                cost = _shift_cost(r0, m0, g0, k0, d, max(1, (max_shift >> lev)))
                better = cost < best
                best = torch.where(better, cost, best)
                best_d = torch.where(better.unsqueeze(-1), d, best_d)
        est = best_d
    out[:, others] = est.clamp(-max_shift, max_shift)
    return out


def _shift_cost(ref: torch.Tensor, ref_ok: torch.Tensor, grey: torch.Tensor, ok: torch.Tensor, d: torch.Tensor,
                limit: int) -> torch.Tensor:
    """Mean truncated absolute difference ``(B, K)`` between ``ref(p)`` and ``grey_k(p + d_k)`` over the pixels
    where both are informative (``inf`` where fewer than 1/8 of the pixels overlap)."""
    sh, _ = _shift_frames(torch.cat([grey.unsqueeze(2), ok.unsqueeze(2)], 2), d, fill_mask=True)
    g, m = sh[:, :, 0], sh[:, :, 1] * ref_ok
    diff = (g - ref).abs().clamp_max(0.1) * m
    cnt = m.sum((-2, -1))
    cost = diff.sum((-2, -1)) / cnt.clamp_min(1.0)
    small = cnt < ref.shape[-2] * ref.shape[-1] / 8.0
    return torch.where(small | (d.abs().amax(-1) > 2 * limit + 2), torch.full_like(cost, math.inf), cost)


def _shift_frames(x: torch.Tensor, d: torch.Tensor, *,
                  fill_mask: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """``y[b, k, ..., p] = x[b, k, ..., clamp(p + d[b, k])]`` for ``x (B, K, C, H, W)`` and integer ``d (B, K, 2)``
    ``(dx, dy)``: a translation with replicated borders (``fill_mask``: the last channel is set to 0 where
    ``p + d`` leaves the frame) and the ``(B, K, H, W)`` mask of ``p + d`` inside the frame."""
    b, k, c, h, w = x.shape
    dev = x.device
    px = torch.arange(w, device=dev).view(1, 1, 1, w) + d[..., 0].view(b, k, 1, 1)
    py = torch.arange(h, device=dev).view(1, 1, h, 1) + d[..., 1].view(b, k, 1, 1)
    inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)  # (B, K, H, W)
    idx = py.clamp(0, h - 1) * w + px.clamp(0, w - 1)
    y = x.reshape(b, k, c, h * w).gather(3, idx.reshape(b, k, 1, h * w).expand(b, k, c, h * w)).view(b, k, c, h, w)
    if fill_mask:
        y = torch.cat([y[:, :, :-1], y[:, :, -1:] * inside.unsqueeze(2).to(y.dtype)], 2)
    return y, inside


def sen2012_merge(aligned: torch.Tensor, exposure: torch.Tensor, response: torch.Tensor, reference_linear: torch.Tensor,
                  alpha: torch.Tensor) -> torch.Tensor:
    """Stage 2: merge the aligned stack and inject the reference where it is well exposed.

    ``(B, N, C, H, W), (B, N), (B, C, L), (B, C, H, W), (B, 1, H, W) -> (B, C, H, W)``:
    ``E = alpha X_ref + (1 - alpha) sum_n w(Z~_n) g(Z~_n) / t_n / sum_n w(Z~_n)`` with the hat weight
    ``w(z) = min(z, 1 - z)`` per channel (seed 002 eq. 3.14-3.15, linear domain: the minimiser of the quadratic
    terms of Sen et al.'s energy). Where no frame is informative in a channel (all weights 0) the shortest exposure
    is used if it is saturated there (``>= 0.5``), the longest otherwise.

    Args:
        aligned: aligned LDR stack ``(B, N, C, H, W)`` in [0, 1].
        exposure: ``(B, N)`` > 0.
        response: inverse response ``(B, C, L)`` or ``(C, L)``.
        reference_linear: ``g(Z_ref) / t_ref`` ``(B, C, H, W)``.
        alpha: reference weight ``(B, 1 or C, H, W)`` in [0, 1] (:func:`alpha_trapezoid`).

    Returns:
        radiance ``(B, C, H, W)`` (relative units of ``g / t``), finite, >= 0.

    Example:
        >>> g = torch.linspace(0, 1, 256).expand(1, 3, 256)
        >>> z = torch.stack([torch.full((3, 2, 2), 0.2), torch.full((3, 2, 2), 0.4)]).unsqueeze(0)
        >>> t = torch.tensor([[1.0, 2.0]])
        >>> e = sen2012_merge(z, t, g, torch.full((1, 3, 2, 2), 0.2), torch.zeros(1, 1, 2, 2))
        >>> [round(v, 4) for v in e[0, :, 0, 0].tolist()]
        [0.2, 0.2, 0.2]
    """
    t = exposure.to(aligned.dtype).view(exposure.shape[0], exposure.shape[1], 1, 1, 1)
    x = apply_response(response, aligned) / t
    wgt = torch.minimum(aligned, 1.0 - aligned).clamp_min(0.0)
    den = wgt.sum(1)
    num = (wgt * x).sum(1)
    order = torch.argsort(exposure, dim=1)
    bidx = torch.arange(aligned.shape[0], device=aligned.device)
    short, long = order[:, 0], order[:, -1]
    x_short, x_long = x[bidx, short], x[bidx, long]
    fallback = torch.where(aligned[bidx, short] >= 0.5, x_short, x_long)
    ok = den > torch.finfo(den.dtype).eps
    merged = torch.where(ok, num / torch.where(ok, den, torch.ones_like(den)), fallback)
    return alpha * reference_linear + (1.0 - alpha) * merged


# ------------------------------------------------------------------------------------------------------- voting


def _vote(src_rows: torch.Tensor, n_src: int, cx: torch.Tensor, cy: torch.Tensor, cs: torch.Tensor,
          own: torch.Tensor | None, tx: torch.Tensor | None, ty: torch.Tensor | None, a_coh: float, a_cmp: float,
          patch_size: int, patch_weight: torch.Tensor | None = None,
          centre: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Bidirectional vote. ``src_rows (M S h w, C)`` pixel-major sources; ``cx, cy, cs (M, h, w)`` matched source
    centres of the target patches (coherence); ``own (M, h, w, C)`` the frame whose patches must appear and ``tx, ty
    (M, h, w)`` the target centres they matched (completeness). Returns numerator ``(M, h, w, C)`` and denominator
    ``(M, h, w, 1)`` of ``a_coh coh + a_cmp comp`` (both terms have ``h w`` patches, so the 1 / N normalisations of
    :func:`~torchhdr.patchmatch.vote_bds` cancel). ``patch_weight (M, h, w)``: weight of every target patch's
    coherence vote (Wexler et al.); ``centre``: each pixel takes only its own match's centre value (no blending)."""
    m, h, w = cx.shape
    c = src_rows.shape[1]
    r = patch_size // 2
    dev, wd = src_rows.device, src_rows.dtype
    num = torch.zeros(m, h, w, c, dtype=wd, device=dev)
    den = torch.zeros(m, h, w, 1, dtype=wd, device=dev)
    if a_coh > 0 and centre:
        base = torch.arange(m, device=dev).view(m, 1, 1) * n_src
        flat = ((base + cs) * h + cy) * w + cx
        num.add_(src_rows.index_select(0, flat.reshape(-1)).view(m, h, w, c), alpha=a_coh)
        den.add_(a_coh)
    elif a_coh > 0:
        pad = (r, r, r, r)
        # flat row of every matched centre; pixels outside the target point at a safe interior row (weight 0)
        base = torch.arange(m, device=dev).view(m, 1, 1) * n_src
        flat = ((base + cs) * h + cy) * w + cx
        flat = F.pad(flat, pad, value=r * w + r)
        if patch_weight is None:
            inside = F.pad(torch.ones(1, h, w, dtype=wd, device=dev), pad)
        else:
            inside = F.pad(patch_weight.to(wd), pad)
        ccoh = torch.zeros(m, h, w, c, dtype=wd, device=dev)
        dcoh = torch.zeros(inside.shape[0], h, w, 1, dtype=wd, device=dev)
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                # the patch centred at p = q - d proposes S(c(p) + d) for q (c(p) keeps r pixels from the border)
                ys, xs = slice(r - dy, r - dy + h), slice(r - dx, r - dx + w)
                idx = flat[:, ys, xs] + (dy * w + dx)
                vals = src_rows.index_select(0, idx.reshape(-1)).view(m, h, w, c)
                ok = inside[:, ys, xs].unsqueeze(-1)
                ccoh.addcmul_(vals, ok)
                dcoh.add_(ok)
        num.add_(ccoh, alpha=a_coh)
        den.add_(dcoh, alpha=a_coh)
    if a_cmp > 0 and own is not None and tx is not None and ty is not None:
        flat_num = torch.zeros(m * h * w, c, dtype=wd, device=dev)
        flat_den = torch.zeros(m * h * w, 1, dtype=wd, device=dev)
        pad4 = (0, 0, r, r, r, r)
        ownp = F.pad(own, pad4)  # (M, h + 2r, w + 2r, C)
        okp = F.pad(torch.ones(m, h, w, 1, dtype=wd, device=dev), pad4)
        tflat = torch.arange(m, device=dev).view(m, 1, 1) * (h * w) + ty * w + tx
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                # own patch s sends own(s + d) to target pixel t(s) + d (inside: target centres keep r from the edge)
                idx = (tflat + (dy * w + dx)).reshape(-1)
                ys, xs = slice(r + dy, r + dy + h), slice(r + dx, r + dx + w)
                ok = okp[:, ys, xs]
                flat_num.index_add_(0, idx, (ownp[:, ys, xs] * ok).reshape(-1, c))
                flat_den.index_add_(0, idx, ok.reshape(-1, 1))
        num.add_(flat_num.view(m, h, w, c), alpha=a_cmp)
        den.add_(flat_den.view(m, h, w, 1), alpha=a_cmp)
    return num, den


# ------------------------------------------------------------------------------------------------------ checks


def _patch_weights(cost: torch.Tensor) -> torch.Tensor:
    """Wexler et al.'s vote weights ``exp(-d / (2 sigma^2))`` ``(M, h, w)`` of the patch distances ``d (M, 1, h, w)``,
    ``sigma^2`` the :data:`VOTE_PERCENTILE` percentile of each image's finite distances (0 where ``d`` is inf)."""
    d = cost[:, 0]
    fin = torch.isfinite(d)
    dd = torch.where(fin, d, torch.full_like(d, math.nan)).flatten(1)
    step = -(-dd.shape[1] // (1 << 20))  # torch.quantile's input limit: a regular subsample of large images
    dd = dd[:, ::step]
    s2 = torch.nanquantile(dd, VOTE_PERCENTILE, dim=1).nan_to_num(1.0).clamp_min(torch.finfo(d.dtype).tiny)
    wgt = torch.exp(-d / (2.0 * s2.view(-1, 1, 1)))
    return torch.where(fin, wgt, torch.zeros_like(wgt))


def _identity_ssd(target: torch.Tensor, own: torch.Tensor, patch_size: int) -> torch.Tensor:
    """Patch SSD ``(M, 1, h, w)`` of the target against its own frame at zero offset (a box sum); ``inf`` within
    ``r`` pixels of the border, where the identity patch would leave the source."""
    r = patch_size // 2
    d2 = (target - own).square().sum(1, keepdim=True)
    ssd = F.avg_pool2d(d2, patch_size, stride=1, padding=r, count_include_pad=True) * (patch_size * patch_size)
    inner = torch.zeros_like(ssd, dtype=torch.bool)
    inner[..., r : ssd.shape[-2] - r, r : ssd.shape[-1] - r] = True
    return torch.where(inner, ssd, torch.full_like(ssd, math.inf))


def _check_args(patch_size: object, scales: object, min_size: object, iterations_coarse: object,
                iterations_fine: object, schedule: object, search_iterations: object, coherence: object,
                completeness: object, window: object, window_scales: object, alpha_low: object, alpha_high: object,
                projection: object, multi_source: object, static_prior: object, init: object, upsample: object,
                prealign: object, channel_alpha: object, clip_bounds: object, vote: object,
                fine_window: object, seed: object) -> None:
    p = check_int(patch_size, "patch_size", minimum=1)
    if p % 2 == 0:
        raise ConfigError(f"patch_size: expected an odd int (patch centred on its pixel), got {p}")
    check_int(scales, "scales", minimum=1)
    check_int(min_size, "min_size", minimum=1)
    check_int(iterations_coarse, "iterations_coarse", minimum=1)
    check_int(iterations_fine, "iterations_fine", minimum=1)
    check_choice(schedule, "schedule", SCHEDULES)
    check_int(search_iterations, "search_iterations", minimum=1)
    a = check_positive(coherence, "coherence", allow_zero=True)
    check_positive(completeness, "completeness", allow_zero=True)
    if a == 0:
        raise ConfigError(
            f"coherence: expected a weight > 0 (every target pixel needs a coherence vote), got {coherence!r}")
    if window is not None:
        check_int(window, "window", minimum=1)
    check_int(window_scales, "window_scales", minimum=0)
    _check_alpha(alpha_low, alpha_high)
    if projection is not None:
        check_int(projection, "projection", minimum=1)
    if not isinstance(multi_source, bool):
        raise ConfigError(f"multi_source: expected a bool, got {multi_source!r}")
    if static_prior is not None:
        check_positive(static_prior, "static_prior", allow_zero=True)
    check_choice(init, "init", ("reference", "merge"))
    check_choice(upsample, "upsample", ("nnf", "radiance"))
    if prealign is not None:
        check_int(prealign, "prealign", minimum=0)
    for name, v in (("channel_alpha", channel_alpha), ("clip_bounds", clip_bounds)):
        if not isinstance(v, bool):
            raise ConfigError(f"{name}: expected a bool, got {v!r}")
    check_choice(vote, "vote", VOTES)
    if fine_window is not None:
        check_int(fine_window, "fine_window", minimum=1)
    check_int(seed, "seed", minimum=0)


def _lut_at(lut: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """``g(values)`` for ``lut (B, C, L)`` and ``values (B, C, M)`` (linear interpolation between LUT levels)."""
    return apply_response(lut, values.unsqueeze(-1)).squeeze(-1)


def _pad(x: torch.Tensor, r: int) -> torch.Tensor:
    """Reflect padding of ``(..., H, W)`` by ``r`` pixels."""
    if r == 0:
        return x
    lead = x.shape[:-2]
    y = F.pad(x.reshape(-1, 1, x.shape[-2], x.shape[-1]), (r, r, r, r), mode="reflect")
    return y.reshape(*lead, y.shape[-2], y.shape[-1])


def _resize(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Anti-aliased bilinear resize of ``(..., H, W)``."""
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    lead = x.shape[:-2]
    y = x.reshape(-1, 1, x.shape[-2], x.shape[-1])
    down = size[0] < x.shape[-2] or size[1] < x.shape[-1]
    y = F.interpolate(y, size=size, mode="bilinear", align_corners=False, antialias=down)
    return y.reshape(*lead, size[0], size[1])


# ---------------------------------------------------------------------------------------------------- the method


def deghost_sen2012(
    images: torch.Tensor,
    exposure: torch.Tensor,
    response: torch.Tensor,
    *,
    reference: int | None = None,
    patch_size: int = 7,
    scales: int = 10,
    min_size: int = 35,
    iterations_coarse: int = 20,
    iterations_fine: int = 1,
    schedule: str = "geometric",
    search_iterations: int = 1,
    coherence: float = 0.7,
    completeness: float = 0.0,
    window: int | None = 3,
    window_scales: int = 10,
    alpha_low: float = 0.02,
    alpha_high: float = 0.98,
    projection: int | None = 8,
    multi_source: bool = True,
    static_prior: float | None = None,
    init: str = "merge",
    upsample: str = "radiance",
    prealign: int | None = 8,
    channel_alpha: bool = False,
    clip_bounds: bool = True,
    vote: str = "weighted",
    fine_window: int | None = None,
    seed: int = 0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Patch-based HDR reconstruction of a dynamic scene (Sen et al. 2012): radiance and the aligned stack.

    ``(B, N, C, H, W), (B, N), (B, C, L) -> radiance (B, C, H, W), aligned (B, N, C, H, W)``. Minimises the HDR
    image synthesis energy (seed 002 eq. 3.44) by the two-stage iteration of the module docstring, coarse to fine:

    1. pyramid :func:`sen2012_scales` (``scales`` levels, coarsest short side ``min_size``), iterations per scale
       :func:`sen2012_iterations` (``iterations_coarse`` -> ``iterations_fine``, ``schedule``); at the coarsest
       scale ``E`` starts as the reference (``init="reference"``: ``g(Z_ref) / t_ref``, i.e. its saturated parts at
       the saturation level) or the plain merge of the stack with the reference injected (``init="merge"``);
    2. per iteration: targets ``l_k(E)``; PatchMatch (:func:`~torchhdr.patchmatch.patchmatch_search`,
       ``search_iterations`` iterations from the previous fields) from each target to all frames re-exposed to its
       exposure (:func:`sen2012_sources`; only frame ``k`` when ``multi_source=False``) and from frame ``k`` back to
       the target; bidirectional vote (``coherence`` / ``completeness``) -> ``Z~_k``; :func:`sen2012_merge` -> ``E``;
    3. between scales the fields are upsampled (:func:`~torchhdr.patchmatch.upsample_nnf`) and ``E`` is
       interpolated (bilinear) with the reference re-injected at the new scale (``upsample``). On the
       ``window_scales`` coarsest scales matches stay within ``window`` pixels (given at the coarsest scale, scaled
       with the image on the next ones).

    Static prior (not in the paper): PatchMatch fits the noise, so in a static region a slightly shifted patch of
    frame ``k`` (or a patch of another frame) often matches the smooth target better than the co-located one, and
    voting such matches blurs the texture; ``static_prior`` keeps the co-located patch where the two are as
    good up to the noise, so that static regions reproduce each frame exactly (no hallucination).

    Four further additions (not in the paper; each an argument, the paper's behaviour reachable), measured on the
    synthetic protocol of ``scripts/eval_deghost.py`` (8 stacks 192 x 256, 3 large moving objects, reference
    saturated on ~1/4 of the pixels, 4 px hand-held shake; PSNR-mu of the whole image with all defaults 31.5 dB,
    gains below against turning that one option off):

    - ``prealign`` (+0.8 dB whole, +3.5 dB in the static pixels, -0.1 dB in the moving ones): a global integer
      translation per frame (:func:`sen2012_translation`) is removed first. Where the reference is saturated nothing
      anchors the search to the reference grid: the target there is made of the frame itself, so its own unshifted
      patches are a perfect, self-consistent match and a shaken frame would be merged where it was captured.
    - ``clip_bounds`` (+3.2 dB whole, +3.7 dB moving): the radiance is kept consistent with the reference's clipping,
      per channel: at least its saturation level ``g(1 - eps) / t_ref`` where the reference is saturated, at most its
      black level where it is black (after every merge, so also in the targets of the search). Background patches that
      are darker than a saturated reference allows then no longer match there.
    - ``vote="weighted"`` (+0.5 dB whole, against ``"mean"``; used at all scales): Wexler et al.'s weighted coherence
      vote, each patch's vote weighted by ``exp(-d / (2 sigma^2))`` of its patch distance ``d`` (``sigma^2`` the 75th
      percentile of the distances of that image): bad matches no longer blur the good ones. ``"centre"`` (each pixel
      takes its own match's centre pixel) and ``"mean"`` (Sen et al.'s uniform vote) are the alternatives.
    - the search window on all scales (``window=3`` at the coarsest scale, ``window_scales=10``, scaled with the
      image: about 16 px at 192 px, 9% of the short side): +1 dB whole against the previous default (8 px on the
      three coarsest scales, then unlimited). Motions beyond that fraction of the image are not found: raise
      ``window`` for larger motion (``window=8``, 23% of the short side, measured 31.0 dB whole against 31.5, and
      below flow on one of the 8 stacks). ``fine_window`` (a window around the upsampled field, "refine, do not
      jump") measured slightly worse and is off.

    The reference slot of ``aligned`` is the input reference (bit for bit); the other slots are the synthesised
    frames, each at its own exposure (saturated where that exposure saturates), in the reference's grid (the
    pre-alignment included).

    Departures from the authors' defaults (about 10 scales, coarsest ~35 px, 50 -> 5 iterations, 0.7 / 0.3): for
    speed (3 exposures at 1 MP: measured 34 s with 2 CPU threads, 47 s with 1, on a shared machine) the defaults
    decrease the iterations geometrically from 20 to 1, search on an 8-D PCA projection of the patches
    (``projection=8``, scales above 16k pixels; the votes use the exact pixels) and run one PatchMatch iteration per
    step; ``iterations_coarse=50, iterations_fine=5, schedule="linear", projection=None`` gives the authors'
    schedule (several times slower), ``completeness=0.3`` the authors' bidirectional vote. Two quality choices
    measured on the synthetic protocol (scripts/eval_deghost.py): the completeness term is off by default
    (``completeness=0``: only coherence votes, no reverse search; +0.3 dB PSNR-mu and 60% of the time there) and the
    trapezoid trusts the reference up to the clipping levels (``alpha_low=0.02, alpha_high=0.98``; a wide
    ``0.2 / 0.9`` trapezoid mixed the synthesised frames into well-exposed moving regions: -1 dB); ``init="merge"``
    (coarsest start from the plain merge) measured better than starting from the reference.

    Args:
        images: LDR stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``), frames as captured (any
            exposure order).
        exposure: exposure times ``(B, N)`` > 0 (only ratios matter).
        response: inverse camera response LUT ``(B, C, L)`` or ``(C, L)`` (B and C may be 1), monotone.
        reference: reference frame index (negative counts from the end); None = the middle frame ``N // 2``.
        patch_size: odd patch side ``P`` (7 in Sen et al.).
        scales: number of pyramid scales (>= 1).
        min_size: short side of the coarsest scale in pixels (>= 1; at least ``patch_size`` is used).
        iterations_coarse / iterations_fine: search-vote-merge iterations at the coarsest / finest scale (>= 1).
        schedule: ``"linear"`` or ``"geometric"`` interpolation of the iterations between the two.
        search_iterations: PatchMatch iterations per step (>= 1).
        coherence / completeness: weights of the two voting terms (coherence > 0, completeness >= 0; 0 skips the
            reverse search).
        window: search window ``|dx|, |dy| <= window`` in pixels of the coarsest scale, scaled with the image on
            the finer ones (None: unlimited).
        window_scales: number of coarsest scales that use the window (0: none; >= ``scales``: all).
        alpha_low / alpha_high: corners of the reference trapezoid :func:`alpha_trapezoid`.
        projection: PCA dimension of the patch search (None: exact SSD search).
        multi_source: draw the coherence patches from all frames (True, Sen et al.'s multi-source BDS) or only from
            the frame itself.
        static_prior: keep the zero offset into the frame itself (static scene) wherever its patch distance is at
            most ``(1 + static_prior)`` times the best match's plus one 8-bit level per patch value: a match that is
            better only by the noise is not motion (None: always the best match; see the note above).
        init: ``"reference"`` or ``"merge"`` (initial radiance at the coarsest scale, see above).
        upsample: how a finer scale starts: ``"radiance"`` (``E`` interpolated bilinearly and the reference
            re-injected; the default, measured slightly better on the synthetic protocol) or ``"nnf"`` (the
            upsampled fields voted with the finer frames, then merged, as in Simakov et al.'s patch synthesis).
        prealign: largest camera-shake translation searched by :func:`sen2012_translation`, in pixels of the full
            image (None or 0: no pre-alignment, as in the paper).
        channel_alpha: the reference weight per channel (True) instead of the minimum over the channels (False,
            the paper's; measured -0.5 to -1.5 dB here: exact channels mixed with synthesised ones mislead the search).
        clip_bounds: keep the radiance consistent with the reference's clipping (see above; False: the paper's).
        vote: coherence vote ``"weighted"`` (Wexler et al.), ``"mean"`` (the paper's) or ``"centre"``.
        fine_window: on the scales after the ``window_scales`` windowed ones, a window of this many pixels around
            the upsampled field (:func:`~torchhdr.patchmatch.patchmatch_search` ``window_from_init``; None: none).
        seed: seed of the ``torch.Generator`` (on the images' device) of the searches; equal seeds give equal results.

    Returns:
        ``(radiance, aligned)``: radiance ``(B, C, H, W)`` (relative units ``g / t``, >= 0, dtype of ``images``)
        and the aligned stack ``(B, N, C, H, W)`` in [0, 1].

    Raises:
        DTypeError: non-float images / response.
        ShapeError: images not 5-D, frames smaller than a patch, response not ``(B, C, L)``-compatible.
        ExposureError: exposure missing, not ``(B, N)``, or not > 0.
        ValueRangeError: images outside [0, 1] or not finite; response not finite.
        ConfigError: bad parameters (also when building the module).
        DeviceError: inputs on different devices.

    References:
        P. Sen, N. K. Kalantari, M. Yaesoubi, S. Darabi, D. B. Goldman and E. Shechtman, "Robust patch-based HDR
        reconstruction of dynamic scenes", ACM TOG 31(6) (SIGGRAPH Asia), 2012; O. Gallo and P. Sen, "Stack-based
        algorithms for HDR capture and reconstruction" (seed 002), section 3.4.3.2, eq. 3.44-3.45; D. Simakov et al.,
        "Summarizing visual data using bidirectional similarity", CVPR 2008; C. Barnes et al., "PatchMatch", 2009.

    Example:
        >>> from torchhdr.testing import synthetic_stack
        >>> s = synthetic_stack(height=24, width=32, generator=0)
        >>> rad, aligned = deghost_sen2012(s.images, s.exposure, s.inverse_response, patch_size=5, scales=2,
        ...                                min_size=12, iterations_coarse=2, iterations_fine=1)
        >>> rad.shape, aligned.shape, bool(torch.equal(aligned[:, 1], s.images[:, 1]))
        (torch.Size([1, 3, 24, 32]), torch.Size([1, 3, 3, 24, 32]), True)
    """
    _check_args(patch_size, scales, min_size, iterations_coarse, iterations_fine, schedule, search_iterations,
                coherence, completeness, window, window_scales, alpha_low, alpha_high, projection, multi_source,
                static_prior, init, upsample, prealign, channel_alpha, clip_bounds, vote, fine_window, seed)
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n, c, h, w = images.shape
    if reference is None:
        ref = n // 2
    else:
        ref = check_int(reference, "reference", minimum=-n, maximum=n - 1) % n
    check_tensor(response, "response")
    check_same_device("images", images, "response", response)
    lut_full = check_response(response, b, c)
    exposure = check_exposure(exposure, b, n)
    check_same_device("images", images, "exposure", exposure)
    p = patch_size
    if h < p or w < p:
        raise ShapeError(f"images: expected frames of at least patch_size x patch_size = {p} x {p}, got {h} x {w}")

    wd = _work_dtype(images.dtype)
    dev = images.device
    if b == 0:
        return images.new_zeros(0, c, h, w), images.clone()
    z_full = images.to(wd)
    lut = lut_full.to(wd)
    t = exposure.to(wd)
    targets = [k for k in range(n) if k != ref]
    kk = len(targets)
    a_coh = float(coherence) / (float(coherence) + float(completeness))
    a_cmp = float(completeness) / (float(coherence) + float(completeness))
    gen = torch.Generator(device=dev).manual_seed(seed)
    slack = float(p * p * c) / 255.0**2  # one 8-bit level per value: differences below this are noise

    sizes = sen2012_scales(h, w, scales=scales, min_size=max(min_size, p))
    iters = sen2012_iterations(len(sizes), coarse=iterations_coarse, fine=iterations_fine, schedule=schedule)
    inside = None
    if prealign is not None and prealign > 0 and kk > 0:
        shifts = _translation(z_full, t, lut, reference=ref, max_shift=prealign, levels=None)
        z_full, inside = _shift_frames(z_full, shifts)
    valid_full = torch.cat([(z_full > CLIP_EPS).all(2, keepdim=True), (z_full < 1.0 - CLIP_EPS).all(2, keepdim=True)],
                           dim=2)  # (B, N, 2, H, W)
    if inside is not None:
        # pixels shifted in from outside the frame (replicated border) are neither informative nor matched from
        valid_full = valid_full & inside.unsqueeze(2)
    t_ref = t[:, ref].view(b, 1, 1, 1)
    clip_levels = torch.tensor([CLIP_EPS, 1.0 - CLIP_EPS], dtype=wd, device=dev).view(1, 1, 2).expand(b, c, 2)
    x_blk, x_sat = (_lut_at(lut, clip_levels) / t_ref.view(b, 1, 1)).unbind(-1)  # (B, C) each
    x_blk, x_sat = x_blk.reshape(b, c, 1, 1), x_sat.reshape(b, c, 1, 1)
    t_k = t[:, targets].reshape(b * kk, 1, 1, 1) if kk else None

    radiance = None
    fwd = rev = None  # NNF states at the previous scale
    z_al = None
    r = p // 2
    for si, ((h0, w0), n_it) in enumerate(zip(sizes, iters)):
        z = _resize(z_full, (h0, w0)).clamp_(0.0, 1.0) if (h0, w0) != (h, w) else z_full
        valid = (_resize(valid_full.to(wd), (h0, w0)) > 0.999) if (h0, w0) != (h, w) else valid_full
        if kk == 0:
            radiance = apply_response(lut, z[:, ref]) / t_ref
            continue
        # reflect-padded by r: border pixels get co-located patches too (source patches stay inside the source)
        z = _pad(z, r)
        valid = _pad(valid.to(wd), r) > 0.5
        hs, ws = h0 + 2 * r, w0 + 2 * r
        x_ref = apply_response(lut, z[:, ref]) / t_ref
        alpha = alpha_trapezoid(z[:, ref], low=alpha_low, high=alpha_high)
        if not channel_alpha:
            alpha = alpha.amin(1, keepdim=True)
        if clip_bounds:
            # what the reference's clipping says: saturated -> E t_ref >= g(1 - eps), black -> <= g(eps)
            lo = torch.where(z[:, ref] >= 1.0 - CLIP_EPS, x_sat, torch.zeros_like(x_ref))
            hi = torch.where(z[:, ref] <= CLIP_EPS, x_blk, torch.full_like(x_ref, math.inf))
        else:
            lo = hi = None

        def merge(stack: torch.Tensor, x_ref: torch.Tensor = x_ref, alpha: torch.Tensor = alpha,
                  lo: torch.Tensor | None = lo, hi: torch.Tensor | None = hi) -> torch.Tensor:
            e = sen2012_merge(stack, t, lut, x_ref, alpha)
            return e if lo is None or hi is None else torch.minimum(torch.maximum(e, lo), hi)
        if radiance is None:
            if init == "merge":
                radiance = merge(z)
            else:
                radiance = x_ref
        else:
            radiance = _pad(_resize(radiance, (h0, w0)).clamp_min_(0.0), r)
            radiance = alpha * x_ref + (1.0 - alpha) * radiance
            if lo is not None:
                radiance = torch.minimum(torch.maximum(radiance, lo), hi)
        src, smask = sen2012_sources(z, t, lut, targets=targets, valid=valid)  # (B, K, N, C, h, w)
        if not multi_source:
            sel = torch.tensor(targets, device=dev)
            src = src[:, torch.arange(kk, device=dev), sel].unsqueeze(2)
            smask = smask[:, torch.arange(kk, device=dev), sel].unsqueeze(2)
        n_src = src.shape[2]
        src = src.reshape(b * kk, n_src, c, hs, ws)
        smask = smask.reshape(b * kk, n_src, 1, hs, ws)
        own = z[:, targets].reshape(b * kk, c, hs, ws)
        src_rows = src.permute(0, 1, 3, 4, 2).reshape(-1, c).contiguous()
        own_rows = own.permute(0, 2, 3, 1).contiguous()
        proj = projection if hs * ws > PROJECTION_MIN_PIXELS else None
        win, around = None, False
        if window is not None and si < window_scales:
            win = max(1, round(window * hs / sizes[0][0]))
        elif fine_window is not None and si > 0:
            win, around = fine_window, True  # refine the upsampled fields, do not jump
        # initial fields: upsampled from the previous scale, identity at the coarsest (own frame)
        own_idx = torch.tensor(targets if multi_source else [0] * kk, device=dev).repeat(b).view(b * kk, 1, 1, 1)
        px = torch.arange(ws, device=dev).view(1, 1, ws)
        py = torch.arange(hs, device=dev).view(1, hs, 1)
        if fwd is None:
            f_off = torch.zeros(b * kk, 2, hs, ws, dtype=torch.long, device=dev)
            f_idx = own_idx.expand(b * kk, 1, hs, ws).contiguous()
            r_off = torch.zeros(b * kk, 2, hs, ws, dtype=torch.long, device=dev)
            first = True
        else:
            f_off, f_idx = upsample_nnf(fwd[0], fwd[1], size=(hs, ws))
            r_off, _ = upsample_nnf(rev, None, size=(hs, ws))
            first = False
            if upsample == "nnf":
                # the finer scale starts from the coarse fields voted with the finer frames (sharp), not from the
                # interpolated radiance (blurred); centres clamped so that every patch lies inside its source
                r = p // 2
                f_off = torch.stack([(px + f_off[:, 0]).clamp(r, ws - 1 - r) - px,
                                     (py + f_off[:, 1]).clamp(r, hs - 1 - r) - py], 1)
                r_off = torch.stack([(px + r_off[:, 0]).clamp(r, ws - 1 - r) - px,
                                     (py + r_off[:, 1]).clamp(r, hs - 1 - r) - py], 1)
                f_idx = torch.where(smask.reshape(b * kk, n_src, hs, ws).gather(1, f_idx), f_idx, own_idx)
                num, den = _vote(src_rows, n_src, px + f_off[:, 0], py + f_off[:, 1], f_idx[:, 0], own_rows,
                                 px + r_off[:, 0], py + r_off[:, 1], a_coh, a_cmp, p)
                lin = radiance.unsqueeze(1) * t_k.view(b, kk, 1, 1, 1)
                tgt = invert_response(lut, lin).reshape(b * kk, c, hs, ws)
                voted = torch.where(den > 0, num / den.clamp_min(torch.finfo(wd).tiny), tgt.permute(0, 2, 3, 1))
                z_al = z.clone()
                z_al[:, targets] = voted.permute(0, 3, 1, 2).reshape(b, kk, c, hs, ws).clamp_(0.0, 1.0)
                radiance = merge(z_al)
        for it in range(n_it):
            tgt = invert_response(lut, (radiance.unsqueeze(1).expand(b, kk, c, hs, ws).reshape(b * kk, c, hs, ws)
                                        * t_k).reshape(b, kk, c, hs, ws)).reshape(b * kk, c, hs, ws)
            f_off, _cost, f_idx = patchmatch_search(
                tgt, src, f_off, f_idx, None, smask, patch_size=p, iterations=search_iterations, window=win,
                window_from_init=around, projection=proj, jump_flood=first and it == 0, generator=gen)
            id_ssd = _identity_ssd(tgt, own, p) if static_prior is not None else None
            if id_ssd is not None:
                keep = id_ssd <= (1.0 + static_prior) * _cost + slack
                f_off = torch.where(keep, torch.zeros_like(f_off), f_off)
                f_idx = torch.where(keep, own_idx, f_idx)
            cx, cy, cs = px + f_off[:, 0], py + f_off[:, 1], f_idx[:, 0]
            tx = ty = None
            if a_cmp > 0:
                r_off, r_cost = patchmatch_search(own, tgt, r_off, None, patch_size=p, iterations=search_iterations,
                                                  window=win, window_from_init=around, projection=proj,
                                                  jump_flood=first and it == 0,
                                                  generator=gen)
                if id_ssd is not None:
                    keep = id_ssd <= (1.0 + static_prior) * r_cost + slack
                    r_off = torch.where(keep, torch.zeros_like(r_off), r_off)
                tx, ty = px + r_off[:, 0], py + r_off[:, 1]
            pw = _patch_weights(_cost) if vote == "weighted" else None
            num, den = _vote(src_rows, n_src, cx, cy, cs, own_rows, tx, ty, a_coh, a_cmp, p, pw, vote == "centre")
            voted = torch.where(den > 0, num / den.clamp_min(torch.finfo(wd).tiny), tgt.permute(0, 2, 3, 1))
            z_al = z.clone()
            z_al[:, targets] = voted.permute(0, 3, 1, 2).reshape(b, kk, c, hs, ws).clamp_(0.0, 1.0)
            radiance = merge(z_al)
        fwd, rev = (f_off, f_idx), r_off
        radiance = radiance[..., r : r + h0, r : r + w0]
        if z_al is not None:
            z_al = z_al[..., r : r + h0, r : r + w0]

    if z_al is None:
        aligned = images.clone()
    else:
        aligned = z_al.to(images.dtype)
        aligned[:, ref] = images[:, ref]
    return radiance.clamp_min(0.0).to(images.dtype), aligned


@register_op(
    "deghost.sen2012",
    inputs=("images", "exposure", "response"),
    outputs=("radiance", "images"),
    function=deghost_sen2012,
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class DeghostSen2012(HDROp):
    """Patch-based HDR reconstruction of dynamic scenes (Sen et al. 2012), module form of :func:`deghost_sen2012`.

    ``forward(images, exposure, response) -> (radiance (B, C, H, W), aligned (B, N, C, H, W))``; in a pipeline the
    aligned stack replaces ``images``.

    Example:
        >>> op = DeghostSen2012(scales=4, iterations_fine=2)
        >>> op.get_config()["scales"], op.get_config()["coherence"]
        (4, 0.7)
    """

    def __init__(self, *, reference: int | None = None, patch_size: int = 7, scales: int = 10, min_size: int = 35,
                 iterations_coarse: int = 20, iterations_fine: int = 1, schedule: str = "geometric",
                 search_iterations: int = 1, coherence: float = 0.7, completeness: float = 0.0,
                 window: int | None = 3, window_scales: int = 10, alpha_low: float = 0.02, alpha_high: float = 0.98,
                 projection: int | None = 8, multi_source: bool = True, static_prior: float | None = None,
                 init: str = "merge", upsample: str = "radiance", prealign: int | None = 8,
                 channel_alpha: bool = False, clip_bounds: bool = True, vote: str = "weighted",
                 fine_window: int | None = None, seed: int = 0) -> None:
        super().__init__()
        _check_args(patch_size, scales, min_size, iterations_coarse, iterations_fine, schedule, search_iterations,
                    coherence, completeness, window, window_scales, alpha_low, alpha_high, projection, multi_source,
                    static_prior, init, upsample, prealign, channel_alpha, clip_bounds, vote, fine_window, seed)
        if reference is not None:
            check_int(reference, "reference")
        self._store_config(reference=reference, patch_size=patch_size, scales=scales, min_size=min_size,
                           iterations_coarse=iterations_coarse, iterations_fine=iterations_fine, schedule=schedule,
                           search_iterations=search_iterations, coherence=coherence, completeness=completeness,
                           window=window, window_scales=window_scales, alpha_low=alpha_low, alpha_high=alpha_high,
                           projection=projection, multi_source=multi_source, static_prior=static_prior, init=init,
                           upsample=upsample, prealign=prealign, channel_alpha=channel_alpha,
                           clip_bounds=clip_bounds, vote=vote, fine_window=fine_window, seed=seed)

    def forward(self, images: torch.Tensor, exposure: torch.Tensor,
                response: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return deghost_sen2012(images, exposure, response, **self.get_config())
