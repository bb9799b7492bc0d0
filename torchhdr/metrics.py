"""Quality metrics for HDR reconstruction (definitions of DESIGN.md section 7; use these everywhere).

Every metric returns one value per image, shape ``(B,)``. HDR radiance is defined up to scale, so the radiance
metrics first scale the estimate by the least-squares factor that best matches the reference
(:func:`scale_to_reference`). Optional masks are bool ``(B, 1, H, W)`` (or ``(B, C, H, W)``), True = pixel counted.

* :func:`psnr_l`: PSNR of linear radiance, both images divided by the reference maximum (peak 1).
* :func:`psnr_mu`: PSNR after mu-law tone mapping ``log(1 + mu x) / log(1 + mu)``, mu = 5000, on the same
  normalised values (Kalantari & Ramamoorthi 2017).
* :func:`log_radiance_rmse`: RMSE of ``log2`` radiance (in stops) on pixels valid in the reference.
* :func:`ssim`: mean SSIM of display images in [0, 1] (kornia).
* :func:`inverse_crf_rmse`: RMSE between inverse camera responses (true curve normalised to ``g(1) = 1``, estimate
  scaled to it by least squares), per channel then averaged (Badki et al., seed 001).
* :func:`flow_epe`: mean end-point error of optical flow in pixels.

Reference pixels that are not finite are never counted (they mark invalid ground truth); non-finite estimates raise
:class:`~torchhdr.core.errors.ValueRangeError`, as does a mask that leaves an image without valid pixels.
"""

from __future__ import annotations

import math

import torch

from .core.checks import check_finite, check_float, check_mask, check_ndim, check_positive, check_same_device
from .core.errors import ShapeError, ValueRangeError

__all__ = [
    "scale_to_reference",
    "psnr_l",
    "psnr_mu",
    "log_radiance_rmse",
    "ssim",
    "inverse_crf_rmse",
    "flow_epe",
]


_LOG_FLOOR = 2.0**-24  # floor of the scaled estimate in log_radiance_rmse, relative to the reference maximum


def _pair(estimate: torch.Tensor, reference: torch.Tensor, layout: str = "(B, C, H, W)") -> None:
    check_float(estimate, "estimate")
    check_float(reference, "reference")
    check_ndim(estimate, 4, "estimate", layout)
    check_ndim(reference, 4, "reference", layout)
    if estimate.shape != reference.shape:
        raise ShapeError(
            f"estimate and reference: expected the same shape {layout}, got {tuple(estimate.shape)} and "
            f"{tuple(reference.shape)}"
        )
    check_same_device("reference", reference, "estimate", estimate)
    check_finite(estimate, "estimate")


def _valid(reference: torch.Tensor, mask: torch.Tensor | None, positive: bool = False) -> torch.Tensor:
    """Pixels counted: finite (and > 0 if ``positive``) reference values inside the mask, ``(B, C, H, W)`` bool."""
    ok = torch.isfinite(reference)
    if positive:
        ok = ok & (reference > 0)
    if mask is not None:
        check_mask(mask, reference.shape, "mask")
        check_same_device("reference", reference, "mask", mask)
        ok = ok & mask
    counts = ok.flatten(1).sum(dim=1)
    if bool((counts == 0).any()):
        empty = torch.nonzero(counts == 0).flatten().tolist()
        raise ValueRangeError(
            f"mask/reference: expected at least one valid pixel per image (finite{' and > 0' if positive else ''} "
            f"reference inside the mask), got none in image(s) {empty}"
        )
    return ok


def _scale(estimate: torch.Tensor, reference: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    acc = torch.float64 if estimate.dtype == torch.float64 else torch.float32
    e = torch.where(ok, estimate, torch.zeros_like(estimate)).to(acc)
    r = torch.where(ok, reference, torch.zeros_like(reference)).to(acc)
    num = (e * r).flatten(1).sum(dim=1)
    den = (e * e).flatten(1).sum(dim=1)
    good = den > torch.finfo(acc).tiny
    return torch.where(good, num / torch.where(good, den, torch.ones_like(den)), torch.ones_like(den))


def _masked_mean(x: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    x = torch.where(ok, x, torch.zeros_like(x))
    return x.flatten(1).sum(dim=1) / ok.flatten(1).sum(dim=1).to(x.dtype)


def scale_to_reference(
    estimate: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Least-squares scale factor per image: ``s = argmin ||s * estimate - reference||^2`` over valid pixels.

    ``(B, C, H, W), (B, C, H, W) -> (B,)``. Use it as ``estimate * s.view(-1, 1, 1, 1)``. An all-zero estimate
    gives ``s = 1``. Accumulates in float32 (float64 for float64 inputs).

    Args:
        estimate: ``(B, C, H, W)`` radiance estimate (finite).
        reference: ``(B, C, H, W)`` ground truth; non-finite pixels are ignored.
        mask: optional bool ``(B, 1, H, W)`` or ``(B, C, H, W)``, True = pixel counted.

    Returns:
        ``(B,)`` factors (dtype of ``estimate``).

    Raises:
        ShapeError: shapes differ or are not 4-D. DTypeError: non-float input or non-bool mask.
        ValueRangeError: non-finite estimate, or no valid pixel in an image.

    Example:
        >>> ref = torch.rand(2, 3, 4, 4) + 0.1
        >>> scale_to_reference(ref * 4.0, ref)
        tensor([0.2500, 0.2500])
    """
    _pair(estimate, reference)
    ok = _valid(reference, mask)
    return _scale(estimate, reference, ok).to(estimate.dtype)


def _normalised(estimate, reference, mask):
    """Scaled estimate and reference, both divided by the reference maximum over valid pixels; plus the mask."""
    _pair(estimate, reference)
    ok = _valid(reference, mask)
    s = _scale(estimate, reference, ok).to(estimate.dtype)
    ref0 = torch.where(ok, reference, torch.zeros_like(reference))
    peak = ref0.flatten(1).amax(dim=1)
    if bool((peak <= 0).any()):
        raise ValueRangeError(
            f"reference: expected a positive maximum over the valid pixels of each image, got {peak.tolist()}"
        )
    est_n = estimate * (s / peak).view(-1, 1, 1, 1)
    ref_n = ref0 / peak.view(-1, 1, 1, 1)
    return est_n, ref_n, ok


def _psnr(a: torch.Tensor, b: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    acc = torch.float64 if a.dtype == torch.float64 else torch.float32
    mse = _masked_mean((a.to(acc) - b.to(acc)) ** 2, ok)
    return (-10.0 * torch.log10(mse)).to(a.dtype)  # mse = 0 -> +inf (identical up to scale)


def psnr_l(estimate: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """PSNR of linear radiance (PSNR-L) in dB, after least-squares scaling, with peak 1 = reference maximum.

    ``(B, C, H, W), (B, C, H, W) -> (B,)``: ``s`` = :func:`scale_to_reference`, ``M`` = max of the valid reference,
    ``PSNR-L = -10 log10(mean((s * estimate / M - reference / M)^2))`` over valid pixels and channels.
    ``+inf`` when the estimate equals the reference up to scale.

    Args:
        estimate: ``(B, C, H, W)`` radiance estimate (finite).
        reference: ``(B, C, H, W)`` ground-truth radiance; non-finite pixels are ignored.
        mask: optional bool ``(B, 1, H, W)`` / ``(B, C, H, W)``.

    Returns:
        ``(B,)`` PSNR in dB.

    Raises:
        ShapeError, DTypeError, ValueRangeError: as :func:`scale_to_reference`; also a non-positive reference max.

    References:
        DESIGN.md section 7; N. K. Kalantari and R. Ramamoorthi, "Deep High Dynamic Range Imaging of Dynamic
        Scenes", SIGGRAPH 2017.

    Example:
        >>> ref = torch.ones(1, 1, 2, 2)
        >>> est = ref.clone(); est[0, 0, 0, 0] = 1.2
        >>> psnr_l(est, ref).round(decimals=2)  # s = 4.2 / 4.44; errors 0.135, -0.054 (x3); mse 0.00676
        tensor([21.7000])
    """
    est_n, ref_n, ok = _normalised(estimate, reference, mask)
    return _psnr(est_n, ref_n, ok)


def psnr_mu(
    estimate: torch.Tensor, reference: torch.Tensor, *, mu: float = 5000.0, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """PSNR after mu-law tone mapping (PSNR-mu) in dB.

    ``(B, C, H, W), (B, C, H, W) -> (B,)``: both images are scaled and normalised as in :func:`psnr_l`, clamped at
    0 and mapped by ``T(x) = log(1 + mu x) / log(1 + mu)``; then ``-10 log10(mean((T(e) - T(r))^2))``.

    Args:
        estimate: ``(B, C, H, W)`` radiance estimate (finite).
        reference: ``(B, C, H, W)`` ground-truth radiance; non-finite pixels are ignored.
        mu: compression parameter (> 0), 5000 as in Kalantari & Ramamoorthi 2017.
        mask: optional bool ``(B, 1, H, W)`` / ``(B, C, H, W)``.

    Returns:
        ``(B,)`` PSNR in dB (``+inf`` for an exact match up to scale).

    Raises:
        ConfigError: ``mu`` not a positive number. Others as :func:`psnr_l`.

    References:
        N. K. Kalantari and R. Ramamoorthi, "Deep High Dynamic Range Imaging of Dynamic Scenes", SIGGRAPH 2017.

    Example:
        >>> ref = torch.rand(1, 3, 8, 8) + 0.01
        >>> bool(psnr_mu(ref * 3.0, ref) > 100)  # equal up to scale: inf, or ~130 dB after float32 rounding
        True
    """
    mu = check_positive(mu, "mu")
    est_n, ref_n, ok = _normalised(estimate, reference, mask)
    denom = math.log1p(mu)
    t_e = torch.log1p(mu * est_n.clamp_min(0.0)) / denom
    t_r = torch.log1p(mu * ref_n.clamp_min(0.0)) / denom
    return _psnr(t_e, t_r, ok)


def log_radiance_rmse(
    estimate: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """RMSE of log2 radiance, in stops, on pixels valid in the reference (finite and > 0), after LS scaling.

    ``(B, C, H, W), (B, C, H, W) -> (B,)``: ``sqrt(mean((log2(max(s * estimate, m)) - log2(reference))^2))`` over
    the valid pixels and channels, where ``s`` is the least-squares factor of :func:`scale_to_reference` on those
    pixels and ``m = 2^-24`` times the largest valid reference value of the image (so a zero / negative estimate
    costs a bounded, large error - up to 24 stops - instead of producing ``-inf``).

    Args:
        estimate: ``(B, C, H, W)`` radiance estimate (finite).
        reference: ``(B, C, H, W)`` ground truth; pixels <= 0 or non-finite are ignored.
        mask: optional bool ``(B, 1, H, W)`` / ``(B, C, H, W)``.

    Returns:
        ``(B,)`` RMSE in stops (log2 units; multiply by ``ln 2`` for natural-log units).

    Raises:
        ShapeError, DTypeError, ValueRangeError: as :func:`scale_to_reference`.

    Example:
        >>> ref = torch.rand(1, 3, 8, 8) + 0.1
        >>> est = ref.clone(); est[:, :, :4] *= 2.0; est[:, :, 4:] *= 0.5   # half +1 stop, half -1 stop
        >>> float(log_radiance_rmse(est, ref)) > 0.9
        True
    """
    _pair(estimate, reference)
    ok = _valid(reference, mask, positive=True)
    acc = torch.float64 if estimate.dtype == torch.float64 else torch.float32
    s = _scale(estimate, reference, ok)
    ref = torch.where(ok, reference, torch.ones_like(reference)).to(acc)
    floor = torch.where(ok, ref, torch.zeros_like(ref)).flatten(1).amax(dim=1) * _LOG_FLOOR
    est = (estimate.to(acc) * s.view(-1, 1, 1, 1)).maximum(floor.view(-1, 1, 1, 1))
    d = torch.log2(est) - torch.log2(ref)
    return torch.sqrt(_masked_mean(d * d, ok)).to(estimate.dtype)


def ssim(
    estimate: torch.Tensor,
    reference: torch.Tensor,
    *,
    window_size: int = 11,
    max_val: float = 1.0,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean structural similarity of display images (a :func:`kornia.metrics.ssim` wrapper).

    ``(B, C, H, W), (B, C, H, W) -> (B,)``: the SSIM map (Gaussian window, 'same' padding) averaged over channels
    and (masked) pixels. Meant for images in [0, 1] (tone-mapped / LDR); no scaling is applied.

    Args:
        estimate: ``(B, C, H, W)`` image.
        reference: ``(B, C, H, W)`` image.
        window_size: odd Gaussian window size (>= 3).
        max_val: dynamic range of the images (1 for [0, 1]).
        mask: optional bool ``(B, 1, H, W)`` / ``(B, C, H, W)`` selecting the pixels averaged.

    Returns:
        ``(B,)`` SSIM in [-1, 1] (1 = identical).

    Raises:
        ShapeError, DTypeError, ValueRangeError: bad shapes / dtypes, non-finite inputs.
        ConfigError: bad ``window_size`` / ``max_val``.

    References:
        Z. Wang, A. C. Bovik, H. R. Sheikh, E. P. Simoncelli, "Image quality assessment: from error visibility to
        structural similarity", IEEE TIP 2004.

    Example:
        >>> x = torch.rand(2, 3, 16, 16)
        >>> ssim(x, x)
        tensor([1., 1.])
    """
    import kornia

    from .core.checks import check_int
    from .core.errors import ConfigError

    window_size = check_int(window_size, "window_size", minimum=3)
    if window_size % 2 == 0:
        raise ConfigError(f"window_size: expected an odd int, got {window_size}")
    max_val = check_positive(max_val, "max_val")
    _pair(estimate, reference)
    check_finite(reference, "reference")
    ok = torch.ones_like(reference, dtype=torch.bool) if mask is None else _valid(reference, mask)
    smap = kornia.metrics.ssim(estimate, reference, window_size, max_val=max_val)
    return _masked_mean(smap, ok.expand_as(smap))


def _resample_lut(lut: torch.Tensor, levels: int) -> torch.Tensor:
    """Linear resampling of ``(B, C, L)`` LUTs onto ``levels`` evenly spaced points in [0, 1]."""
    n = lut.shape[-1]
    if n == levels:
        return lut
    pos = torch.linspace(0, n - 1, levels, dtype=lut.dtype, device=lut.device)
    lo = pos.floor().clamp(0, n - 2)
    frac = pos - lo
    lo_i = lo.long()
    return lut[..., lo_i] * (1 - frac) + lut[..., lo_i + 1] * frac


def inverse_crf_rmse(estimate: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """RMSE between an estimated and a true inverse camera response, per stack.

    ``(B, C, L) or (C, L), (B, C, L') or (C, L') -> (B,)`` (``(1,)`` when both are 2-D; B broadcasts from 1).
    The true curve is normalised to ``g(1) = 1`` per channel; the estimate is resampled onto the truth's levels
    (linear interpolation) if ``L != L'`` and scaled per channel by its least-squares factor to the truth; the RMSE
    over the levels ``z in [0, 1]`` is taken per channel and averaged over channels.

    Args:
        estimate: estimated inverse response LUT (linear values, any scale; e.g. ``exp`` of Debevec's ``g``).
        truth: true inverse response LUT with ``truth[..., -1] > 0``.

    Returns:
        ``(B,)`` RMSE in units of the normalised response (``g(1) = 1``).

    Raises:
        ShapeError: not 2-D / 3-D, or batch / channel counts that do not broadcast.
        DTypeError: non-float input. ValueRangeError: non-finite values or ``truth[..., -1] <= 0``.

    References:
        A. Badki, N. K. Kalantari, P. Sen, "Robust Radiometric Calibration for Dynamic Scenes in the Wild",
        ICCP 2015 (seed 001): RMSE between estimated and ground-truth CRFs (DoRF curves). DESIGN.md section 7.

    Example:
        >>> z = torch.linspace(0, 1, 256)
        >>> truth = z.pow(2.2).expand(3, 256)
        >>> bool(inverse_crf_rmse(7.0 * truth, truth) < 1e-6)
        True
    """
    check_float(estimate, "estimate")
    check_float(truth, "truth")
    est = estimate.unsqueeze(0) if estimate.dim() == 2 else estimate
    tru = truth.unsqueeze(0) if truth.dim() == 2 else truth
    check_ndim(est, 3, "estimate", "(B, C, L) or (C, L)")
    check_ndim(tru, 3, "truth", "(B, C, L) or (C, L)")
    check_same_device("truth", tru, "estimate", est)
    if est.shape[-1] < 2 or tru.shape[-1] < 2:
        raise ShapeError(f"estimate, truth: expected L >= 2 levels, got {tuple(est.shape)} and {tuple(tru.shape)}")
    try:
        bshape = torch.broadcast_shapes(est.shape[:2], tru.shape[:2])
    except RuntimeError:
        raise ShapeError(
            f"estimate and truth: expected (B, C, L) with broadcastable B and C, got {tuple(estimate.shape)} and "
            f"{tuple(truth.shape)}"
        ) from None
    check_finite(est, "estimate")
    check_finite(tru, "truth")
    acc = torch.float64 if torch.float64 in (est.dtype, tru.dtype) else torch.float32
    tru = tru.to(acc)
    end = tru[..., -1:]
    if bool((end <= 0).any()):
        raise ValueRangeError(f"truth: expected g(1) = truth[..., -1] > 0 per channel, got {end.flatten().tolist()}")
    tru = (tru / end).expand(*bshape, tru.shape[-1])
    est = _resample_lut(est.to(acc), tru.shape[-1]).expand(*bshape, tru.shape[-1])
    num = (est * tru).sum(dim=-1, keepdim=True)
    den = (est * est).sum(dim=-1, keepdim=True)
    good = den > torch.finfo(acc).tiny
    s = torch.where(good, num / torch.where(good, den, torch.ones_like(den)), torch.ones_like(den))
    rmse = torch.sqrt(((s * est - tru) ** 2).mean(dim=-1))  # (B, C)
    out_dtype = torch.promote_types(estimate.dtype, truth.dtype)
    return rmse.mean(dim=-1).to(out_dtype)


def flow_epe(flow: torch.Tensor, truth: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean end-point error of optical flow in pixels, per image.

    ``(B, 2, H, W), (B, 2, H, W) -> (B,)``: ``mean_p sqrt((u - u*)^2 + (v - v*)^2)`` over the pixels where ``mask``
    (``(B, 1, H, W)`` bool, e.g. unoccluded) is True and the truth is finite.

    Args:
        flow: ``(B, 2, H, W)`` estimated flow ``(dx, dy)`` (finite).
        truth: ``(B, 2, H, W)`` ground truth; pixels with a non-finite component are ignored.
        mask: optional bool ``(B, 1, H, W)``.

    Returns:
        ``(B,)`` EPE in pixels.

    Raises:
        ShapeError: shapes differ, not 4-D, or not 2 channels. DTypeError, ValueRangeError: as above.

    Example:
        >>> f = torch.zeros(1, 2, 4, 4)
        >>> t = torch.stack([torch.full((4, 4), 3.0), torch.full((4, 4), 4.0)])[None]
        >>> flow_epe(f, t)
        tensor([5.])
    """
    _pair(flow, truth, "(B, 2, H, W)")
    if flow.shape[1] != 2:
        raise ShapeError(f"flow: expected 2 channels (dx, dy) in (B, 2, H, W), got shape {tuple(flow.shape)}")
    if mask is not None:
        check_mask(mask, (flow.shape[0], 1, *flow.shape[2:]), "mask")
    fin = torch.isfinite(truth).all(dim=1, keepdim=True)
    ok = _valid(torch.where(fin, torch.zeros_like(truth[:, :1]), torch.full_like(truth[:, :1], float("nan"))), mask)
    t = torch.where(fin, truth, torch.zeros_like(truth))
    acc = torch.float64 if flow.dtype == torch.float64 else torch.float32
    err = torch.sqrt(((flow.to(acc) - t.to(acc)) ** 2).sum(dim=1, keepdim=True))
    return _masked_mean(err, ok).to(flow.dtype)
