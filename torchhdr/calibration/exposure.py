"""Exposure-ratio estimation for stacks whose EXIF exposure times are wrong or missing.

With a known inverse response ``g`` no pixel correspondences are needed: the intensity mapping function (IMF)
``tau_n`` from frame ``n`` to the reference follows from the two histograms alone (histogram specification,
Grossberg & Nayar 2003, :func:`torchhdr.imf.histogram.match_histograms`). A scene point of radiance ``E`` gives
``g(z) = t_n E`` in frame ``n`` and ``g(tau_n(z)) = t_ref E`` in the reference, so for every level ``z``::

    t_n / t_ref = g(z) / g(tau_n(z))

The log of this ratio is averaged over the levels ``z`` with both ``z`` and ``tau_n(z)`` in ``(low, high)``
(weights: the pixel counts of frame ``n`` at ``z``), per channel, then over the channels (weighted by their counts).

Without a response the ratios are initialised by the same estimator with a linear response (the IMF slope in the
mid-tones) and refined jointly with a polynomial inverse response by Mitsunaga & Nayar's alternation
(:func:`~torchhdr.calibration.mitsunaga_nayar.solve_mitsunaga_nayar`) on grid samples. That case suffers from the
exponential ambiguity of self-calibration (Grossberg & Nayar 2003): if ``(g, R)`` explains the data, so does
``(g^gamma, R^gamma)``; the low polynomial order and ``g(0) = 0``, ``g(1) = 1`` resolve it only approximately.
"""

from __future__ import annotations

import torch

from ..core.checks import (
    check_int,
    check_positive,
    check_probability,
    check_response,
    check_same_device,
    check_stack,
)
from ..core.errors import ConfigError, ShapeError, ValueRangeError
from ..imf.histogram import level_histograms, match_histograms
from .mitsunaga_nayar import solve_mitsunaga_nayar
from .sampling import gather_samples, sample_grid

__all__ = ["estimate_exposure_ratios", "imf_log_ratios"]


def _interp(lut: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Linear interpolation of ``lut (B, C, L)`` at ``x (B, N, C, K)`` in [0, 1] -> ``(B, N, C, K)``."""
    b, n, c = x.shape[:3]
    n_levels = lut.shape[-1]
    pos = x.clamp(0.0, 1.0) * (n_levels - 1)
    i0 = pos.floor().long().clamp(max=n_levels - 2)
    frac = pos - i0.to(pos.dtype)
    table = lut.unsqueeze(1).expand(b, n, c, n_levels)
    v0 = torch.gather(table, -1, i0)
    v1 = torch.gather(table, -1, i0 + 1)
    return v0 + frac * (v1 - v0)


def imf_log_ratios(
    images: torch.Tensor,
    response: torch.Tensor,
    *,
    reference: int | None = None,
    low: float = 0.05,
    high: float = 0.95,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel log exposure ratios ``log(t_n / t_ref)`` from histogram IMFs and a known inverse response.

    ``(B, N, C, H, W), (B, C, L) | (C, L) -> (B, N, C), (B, N, C)``: the weighted mean over levels ``z`` of
    ``log g(z) - log g(tau_n(z))`` and the total weight (pixel count of frame ``n`` at the levels used). The
    histograms use the ``L`` levels of the LUT (``z_i = i / (L - 1)``). No correspondence between pixels is used.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1], ``N >= 2``.
        response: inverse response LUT ``(B, C, L)`` or ``(C, L)`` (``C`` or ``B`` may be 1), increasing.
        reference: reference frame index (negative counts from the end); None = ``N // 2``.
        low, high: levels ``z`` and ``tau_n(z)`` must lie strictly inside ``(low, high)``.

    Returns:
        ``(log_ratio, weight)``, both ``(B, N, C)`` float64 on the device of ``images``; where ``weight`` is 0 the
        log ratio is 0 (no information). The reference row is 0 with its full weight.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack or response.
        DeviceError: response on another device.
        ConfigError: bad ``reference``, ``low``, ``high``.

    References:
        M. D. Grossberg and S. K. Nayar, "Determining the camera response from images: What is knowable?",
        IEEE TPAMI 25(11), 2003; seed 002 (section 3.3.1).

    Example:
        >>> z = torch.linspace(0, 1, 64).reshape(1, 1, 1, 8, 8)
        >>> stack = torch.cat([0.5 * z, z], dim=1)
        >>> lr, w = imf_log_ratios(stack, torch.linspace(0, 1, 256).reshape(1, 256), reference=1)
        >>> round(float(lr[0, 0, 0].exp()), 2)
        0.5
    """
    b, n, c, ref, low, high = _check_common(images, reference, low, high)
    lut = check_response(response, b, c)
    check_same_device("images", images, "response", lut)
    n_levels = lut.shape[-1]
    f64 = torch.float64
    lut = lut.to(f64)
    hist = level_histograms(images, levels=n_levels)  # (B, N, C, L)
    tau = match_histograms(
        hist, hist[:, ref : ref + 1].expand_as(hist)
    )  # (B, N, C, L) float64
    z = torch.linspace(0.0, 1.0, n_levels, dtype=f64, device=images.device)
    g_z = lut.unsqueeze(1).expand(b, n, c, n_levels)
    g_tau = _interp(lut, tau)
    tiny = torch.finfo(f64).tiny
    use = (
        (z > low)
        & (z < high)
        & (tau > low)
        & (tau < high)
        & (g_z > tiny)
        & (g_tau > tiny)
    )
    w = torch.where(use, hist.to(f64), torch.zeros((), dtype=f64, device=images.device))
    one = torch.ones((), dtype=f64, device=images.device)
    d = torch.where(
        use,
        torch.where(use, g_z, one).log() - torch.where(use, g_tau, one).log(),
        0.0 * one,
    )
    tot = w.sum(-1)
    log_ratio = torch.where(
        tot > 0, (w * d).sum(-1) / torch.where(tot > 0, tot, one), 0.0 * one
    )
    is_ref = (torch.arange(n, device=images.device) == ref).reshape(1, n, 1)
    log_ratio = torch.where(is_ref, 0.0 * one, log_ratio)
    return log_ratio, tot


def estimate_exposure_ratios(
    images: torch.Tensor,
    response: torch.Tensor | None = None,
    *,
    reference: int | None = None,
    low: float = 0.05,
    high: float = 0.95,
    order: int = 3,
    samples: int = 1000,
    init_gamma: float = 1.0,
) -> torch.Tensor:
    """Relative exposure times ``t_n / t_ref`` of a stack whose exposure times are unknown or unreliable.

    ``(B, N, C, H, W)[, (B, C, L) | (C, L)] -> (B, N)``, reference frame exactly 1.

    With ``response`` (an inverse response ``g``, e.g. calibrated on another stack of the same camera): the IMF
    ``tau_n`` from frame ``n`` to the reference is built by histogram specification (no pixel correspondences:
    frames may be misaligned or even pixel-shuffled, as long as they see the same scene content) and
    ``log(t_n / t_ref)`` is the count-weighted mean over levels ``z`` (``z``, ``tau_n(z)`` in ``(low, high)``) of
    ``log g(z) - log g(tau_n(z))`` (:func:`imf_log_ratios`), averaged over the channels weighted by their counts.

    Without ``response``: initial ratios from the same estimator with ``g(z) = z^init_gamma`` (default linear: the
    IMF slope in the mid-tones), frames sorted by them, then :func:`~torchhdr.calibration.mitsunaga_nayar.solve_mitsunaga_nayar`
    (order ``order``, ``refine_ratios=True``) on about ``samples`` grid pixels refines the ratios jointly with a
    polynomial inverse response. This needs aligned frames (it reads pixel correspondences), and the result is
    only determined up to the exponential ambiguity ``(g, R) -> (g^gamma, R^gamma)`` of self-calibration, which the
    polynomial model resolves only approximately: expect errors of several percent to tens of percent on
    strongly non-linear cameras (measured on a gamma-2.2 synthetic stack 2 stops apart: see the tests).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1], ``N >= 2``, frames in any order.
        response: optional inverse response LUT ``(B, C, L)`` or ``(C, L)``, levels ``z_i = i / (L - 1)``,
            increasing; histograms use its ``L`` levels.
        reference: reference frame index (negative counts from the end); None = middle frame ``N // 2``.
        low, high: well-exposed window, ``0 <= low < high <= 1``.
        order: polynomial order of the self-calibration without a response (>= 1).
        samples: requested number of grid samples without a response (>= 1).
        init_gamma: without a response, the initial ratios assume ``g(z) = z^init_gamma`` (> 0; 1 = linear, the
            IMF slope; 2.2 fits a pure gamma-2.2 camera). Because of the ambiguity the refinement stays near this
            start on power-law-like data, so this prior largely decides the answer; a wrong prior can be far off
            (real JPEG stack frobisher, true 1/8, 1, 8: linear start 0.22, 1, 4.5; init_gamma = 2.2: 0.0012, 1, 370).

    Returns:
        ``(B, N)`` relative exposure times, reference = 1, dtype and device of ``images``.

    Raises:
        ShapeError: not ``(B, N, C, H, W)``, ``N < 2``, or a bad response shape.
        DTypeError: non-float images or response.
        ValueRangeError: images outside [0, 1] or not finite; a frame with no usable overlap with the reference
            (no level with both ``z`` and ``tau_n(z)`` inside ``(low, high)``), named by stack and frame index.
        DeviceError: response on another device.
        ConfigError: bad ``reference``, ``low``, ``high``, ``order``, ``samples``.

    References:
        M. D. Grossberg and S. K. Nayar, "Determining the camera response from images: What is knowable?",
        IEEE TPAMI 25(11), 2003. T. Mitsunaga and S. K. Nayar, "Radiometric Self Calibration", CVPR 1999.
        Seed 002 (O. Gallo and P. Sen, "Stack-Based Algorithms for HDR Capture and Reconstruction"), 3.3.

    Example:
        >>> scene = torch.logspace(-2, 0, 256).reshape(1, 1, 1, 16, 16)
        >>> t = torch.tensor([0.25, 1.0, 4.0]).reshape(1, 3, 1, 1, 1)
        >>> stack = (scene * t).clamp(0, 1)
        >>> r = estimate_exposure_ratios(stack, torch.linspace(0, 1, 256).reshape(1, 256))
        >>> [round(v, 2) for v in r[0].tolist()]
        [0.25, 1.0, 4.0]
    """
    b, n, c, ref, low, high = _check_common(images, reference, low, high)
    order = check_int(order, "order", minimum=1)
    samples = check_int(samples, "samples", minimum=1)
    init_gamma = check_positive(init_gamma, "init_gamma")
    dev, f64 = images.device, torch.float64
    if b * c == 0:
        return images.new_ones(b, n)
    if response is None:
        levels = 256
        lut = (
            torch.linspace(0.0, 1.0, levels, dtype=f64, device=dev)
            .pow(init_gamma)
            .to(images.dtype)
            .reshape(1, levels)
        )
    else:
        lut = response
    log_ratio, weight = imf_log_ratios(images, lut, reference=ref, low=low, high=high)
    tot = weight.sum(-1)  # (B, N)
    if bool((tot <= 0).any()):  # host sync: error path check
        bad = [(int(i), int(j)) for i, j in (tot <= 0).nonzero().tolist()]
        raise ValueRangeError(
            f"images: expected every frame to share well-exposed levels ({low}, {high}) with the reference frame "
            f"{ref} (z and tau_n(z) both inside), got no usable overlap for (stack, frame) {bad}"
        )
    log_t = (log_ratio * weight).sum(-1) / tot  # (B, N)
    is_ref = (torch.arange(n, device=dev) == ref).unsqueeze(0)
    log_t = torch.where(is_ref, torch.zeros((), dtype=f64, device=dev), log_t)
    if response is None:
        log_t = _refine_mitsunaga_nayar(
            images, log_t, ref, order=order, samples=samples
        )
    out = log_t.exp()
    return torch.where(is_ref, torch.ones((), dtype=f64, device=dev), out).to(
        images.dtype
    )


def _refine_mitsunaga_nayar(
    images: torch.Tensor, log_t: torch.Tensor, ref: int, *, order: int, samples: int
) -> torch.Tensor:
    """Refine initial ``log(t_n / t_ref)`` ``(B, N)`` by Mitsunaga & Nayar's alternation on grid samples."""
    b, n = images.shape[:2]
    sorted_log, idx = log_t.sort(dim=1)  # ascending exposure
    z = gather_samples(images, sample_grid(images, samples=samples)).to(
        torch.float64
    )  # (B, P, N, C)
    z = torch.gather(z, 2, idx.reshape(b, 1, n, 1).expand_as(z))
    ratios = (sorted_log[:, :-1] - sorted_log[:, 1:]).exp()  # R_q = e_q / e_{q+1}
    _, r = solve_mitsunaga_nayar(z, ratios, order=order, refine_ratios=True)
    # cumulative log exposure of the sorted frames (first = 0), then back to capture order and relative to ref
    cum = torch.cat(
        [
            torch.zeros(b, 1, dtype=torch.float64, device=images.device),
            (-r.log()).cumsum(dim=1),
        ],
        dim=1,
    )
    out = torch.empty_like(cum).scatter_(1, idx, cum)
    return out - out[:, ref : ref + 1]


def _check_common(images, reference, low, high):
    check_stack(images)
    b, n, c = images.shape[:3]
    if n < 2:
        raise ShapeError(
            f"images: expected at least 2 exposures (N >= 2) to estimate exposure ratios, got shape {tuple(images.shape)}"
        )
    if reference is None:
        ref = n // 2
    else:
        ref = check_int(reference, "reference", minimum=-n, maximum=n - 1) % n
    low = check_probability(low, "low")
    high = check_probability(high, "high")
    if not low < high:
        raise ConfigError(
            f"low, high: expected low < high, got low = {low}, high = {high}"
        )
    return b, n, c, ref, low, high
