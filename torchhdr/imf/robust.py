"""Robust intensity mapping functions under large scene motion (Badki, Kalantari, Sen 2015, section 3.2).

Histogram specification (:func:`~torchhdr.imf.histogram.imf_histogram`) needs both frames to show the same scene
radiances; a large moving object breaks that. Badki et al. first remove the pixel correspondences that a large
motion makes inconsistent, then run histogram specification on the rest:

1. optional global pre-alignment: frame ``n`` is warped onto the reference grid by a caller-given homography
   (bilinear ``grid_sample``); pixels that fall outside frame ``n`` are excluded;
2. the joint histogram of the pairs ``(I_n(p), I_ref(p))`` over the valid pixels (one ``bincount``,
   ``256 x 256`` cells per stack, frame and channel);
3. per bin of the x intensity, the dominant mode of the other frame's intensities by mean shift (fixed bandwidth
   0.15, flat kernel as in mean-shift clustering, or Gaussian), run from several seeds per bin on the bin's 1-D
   histogram, keeping the mode of largest density, then refined by a few steps with a window of a quarter of the
   bandwidth (so that a nearby moving-object cluster does not drag the mode); vectorised over all bins, channels,
   frames and stacks (flat windows by prefix sums). A mode is valid when at least 4 pixels, and 5 % of the mean
   per-bin count, lie within the bandwidth of it;
4. RANSAC over monotone cubic Hermite splines (Fritsch-Carlson / PCHIP slopes) through ``(0, 0)``, ``(1, 1)`` and
   1-4 random, monotone and well separated control points drawn among the valid modes (the count grows with the x
   range the valid modes span). The score counts the modes within ``threshold`` of the spline, each weighted by its
   pixel support and by the MSAC credit ``1 - (r / threshold)^2`` of its residual. (The paper counts modes; with
   the support weights a moving object that spreads over many sparsely populated bins cannot outvote the static
   scene, and with the MSAC credit the closer of two hypotheses wins. Both measured better on pasted objects.);
5. inlier pixels = pairs within ``threshold`` of the best spline; the final IMF is histogram specification
   (:func:`~torchhdr.imf.histogram.match_histograms`) over the inlier pixels only, the same pixels in both frames.
   Where no inlier mode lies within 2 bins, the spline has no support; there a pair is kept when it lies between
   the values of the nearest inlier modes on either side (0 / 1 past the ends) +- ``threshold``, the band that
   monotonicity allows. Otherwise static pixels in sparsely populated ranges (e.g. just below saturation) would be
   lost and their levels left empty.

Orientation (a generalisation the paper does not need to spell out): the pairs of a static scene trace a monotone
path from ``(0, 0)`` to ``(1, 1)``; where the brighter frame saturates first the path runs flat at ``y = 1``, which a
function ``y = S(x)`` through ``(1, 1)`` represents, but seen from the brighter frame it is a vertical segment at
``x = 1``, which no function represents. Steps 3-5 therefore put the DARKER frame of each pair (lower mean value
over the valid pixels) on the x axis, whichever of ``n`` / reference it is. The final LUT maps frame ``n`` to the
reference in any case.

Clipped values: pairs whose darker value is clipped (level 0 or 255 of the 256-level joint histogram, i.e. within
half a 1/255 step of 0 or 1) are left out of the mode fitting: a clipped value stands for a whole range of the other
frame's values. Clipped values of the brighter frame stay in: ``tau`` is clipped too, so they are true function
values. In step 5 every pixel is tested, clipped ones included; ``S(0) = 0`` and ``S(1) = 1`` keep the consistent
black and saturated pairs.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ..core.checks import (
    check_choice,
    check_float,
    check_frames,
    check_int,
    check_mask,
    check_positive,
    check_same_device,
    check_tensor,
    check_values,
    value_checks,
    value_checks_enabled,
)
from ..core.numerics import codes_to_float
from ..core.errors import ConfigError, ShapeError, ValueRangeError
from ..core.registry import HDROp, register_op
from .histogram import level_histograms, match_histograms

__all__ = [
    "KERNELS",
    "IMFRobust",
    "histogram_modes",
    "imf_robust",
    "joint_histograms",
    "monotone_hermite",
    "ransac_monotone_spline",
]

#: mean-shift kernels accepted by ``kernel``.
KERNELS: tuple[str, ...] = ("flat", "gaussian")

#: resolution (levels per axis) of the joint histogram of steps 2-4.
_JOINT = 256
#: mean-shift iterations (fixed: no data-dependent stopping).
_MS_ITERS = 30
#: the chosen mode is refined with a flat window of this fraction of the bandwidth ...
_REFINE_FACTOR = 0.25
#: ... for this many steps.
_REFINE_ITERS = 10
#: number of spline LUT entries used to test the pairs (step 5) and returned by ransac_monotone_spline.
_SPLINE_LUT = 1024
#: largest number of knots drawn per hypothesis.
_MAX_KNOTS = 4
#: a mode is valid when at least this fraction of the mean bin occupancy lies within the bandwidth of it ...
_MIN_SUPPORT_FRACTION = 0.05
#: ... and at least this many pixels.
_MIN_SUPPORT_PIXELS = 4
#: the spline band applies within this many x bins of an inlier mode; farther out the monotone envelope.
_SUPPORT_BINS = 2
#: RANSAC evaluates at most this many (row, hypothesis, mode) spline values at once.
_RANSAC_CHUNK = 1 << 21


# ------------------------------------------------------------------------------------------------- Hermite spline
def _pchip_slopes(xk: torch.Tensor, yk: torch.Tensor) -> torch.Tensor:
    """Fritsch-Carlson shape-preserving knot slopes (the PCHIP rule): weighted harmonic mean of the neighbouring
    secants inside (0 at a local extremum), a shape-preserving one-sided three-point formula at both ends."""
    h = xk.diff(dim=-1)
    delta = yk.diff(dim=-1) / h
    k = xk.shape[-1]
    if k == 2:
        return torch.cat([delta, delta], dim=-1)
    d0, d1 = delta[..., :-1], delta[..., 1:]
    h0, h1 = h[..., :-1], h[..., 1:]
    w1 = 2 * h1 + h0
    w2 = h1 + 2 * h0
    same = (d0 * d1) > 0
    one = torch.ones_like(d0)
    inner = torch.where(same, (w1 + w2) / (w1 / torch.where(same, d0, one) + w2 / torch.where(same, d1, one)),
                        torch.zeros_like(d0))

    def end(hA, hB, dA, dB):
        d = ((2 * hA + hB) * dA - hA * dB) / (hA + hB)
        d = torch.where(torch.sign(d) != torch.sign(dA), torch.zeros_like(d), d)
        cap = (torch.sign(dA) != torch.sign(dB)) & (d.abs() > 3 * dA.abs())
        return torch.where(cap, 3 * dA, d)

    first = end(h[..., :1], h[..., 1:2], delta[..., :1], delta[..., 1:2])
    last = end(h[..., -1:], h[..., -2:-1], delta[..., -1:], delta[..., -2:-1])
    return torch.cat([first, inner, last], dim=-1)


def _pchip(xk: torch.Tensor, yk: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Unchecked :func:`monotone_hermite`: knots ``(..., K)``, points ``(..., Q)`` with equal leading dims."""
    d = _pchip_slopes(xk, yk)
    k = xk.shape[-1]
    xq = torch.maximum(torch.minimum(x, xk[..., -1:]), xk[..., :1])
    i = (torch.searchsorted(xk.contiguous(), xq.contiguous(), right=True) - 1).clamp(0, k - 2)
    x0, x1 = xk.gather(-1, i), xk.gather(-1, i + 1)
    y0, y1 = yk.gather(-1, i), yk.gather(-1, i + 1)
    m0, m1 = d.gather(-1, i), d.gather(-1, i + 1)
    h = x1 - x0
    t = ((xq - x0) / h).clamp(0.0, 1.0)
    t2 = t * t
    t3 = t2 * t
    return ((2 * t3 - 3 * t2 + 1) * y0 + (t3 - 2 * t2 + t) * h * m0
            + (3 * t2 - 2 * t3) * y1 + (t3 - t2) * h * m1)


def monotone_hermite(x_knots: torch.Tensor, y_knots: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Monotone piecewise cubic Hermite interpolation (Fritsch & Carlson 1980, the PCHIP slope rule), batched.

    ``(..., K), (..., K), (..., Q) -> (..., Q)``: the cubic Hermite spline through the knots ``(x_k, y_k)`` with
    shape-preserving slopes (weighted harmonic mean of the adjacent secants, zero at local extrema, a one-sided
    three-point formula at the ends), evaluated at ``x``. It interpolates the knots, is C1, and is monotone wherever
    the knot values are; with ``K = 2`` it is the straight line. Points outside ``[x_0, x_{K-1}]`` take the end
    values. Leading dims broadcast.

    Args:
        x_knots: strictly increasing knot abscissae ``(..., K)``, ``K >= 2``, floating point.
        y_knots: knot values ``(..., K)``.
        x: evaluation points ``(..., Q)``.

    Returns:
        spline values ``(..., Q)`` (leading dims broadcast), the promoted dtype of the inputs.

    Raises:
        DTypeError: a non-floating input.
        ShapeError: knot shapes differ, ``K < 2``, or the leading dims do not broadcast.
        ValueRangeError: non-finite values, or knots not strictly increasing (a value check).

    References:
        F. N. Fritsch and R. E. Carlson, "Monotone piecewise cubic interpolation", SIAM J. Numer. Anal. 17(2), 1980;
        F. N. Fritsch and J. Butland, "A method for constructing local monotone piecewise cubic interpolants",
        SIAM J. Sci. Stat. Comput. 5(2), 1984 (the harmonic-mean slopes); used by Badki et al. 2015 (seed 001).

    Example:
        >>> xk = torch.tensor([0.0, 0.3, 0.6, 1.0])
        >>> yk = torch.tensor([0.0, 0.8, 0.9, 1.0])
        >>> y = monotone_hermite(xk, yk, torch.linspace(0, 1, 101))
        >>> bool((y.diff() >= 0).all()), round(float(monotone_hermite(xk, yk, torch.tensor([0.3]))), 6)
        (True, 0.8)
    """
    for name, t in (("x_knots", x_knots), ("y_knots", y_knots), ("x", x)):
        check_float(t, name)
        if t.dim() < 1:
            raise ShapeError(f"{name}: expected at least 1 dim (..., K) / (..., Q), got a 0-d tensor")
    if x_knots.shape != y_knots.shape or x_knots.shape[-1] < 2:
        raise ShapeError(
            f"x_knots, y_knots: expected one shape (..., K) with K >= 2, got {tuple(x_knots.shape)} "
            f"and {tuple(y_knots.shape)}"
        )
    check_same_device("x_knots", x_knots, "y_knots", y_knots)
    check_same_device("x_knots", x_knots, "x", x)
    try:
        lead = torch.broadcast_shapes(x_knots.shape[:-1], x.shape[:-1])
    except RuntimeError:
        raise ShapeError(
            f"x: expected leading dims broadcastable with the knots' {tuple(x_knots.shape[:-1])}, "
            f"got {tuple(x.shape)}"
        ) from None
    for name, t in (("x_knots", x_knots), ("y_knots", y_knots), ("x", x)):
        check_values(t, name)
    if value_checks_enabled() and x_knots.numel() and not bool((x_knots.diff(dim=-1) > 0).all()):
        raise ValueRangeError(
            f"x_knots: expected strictly increasing knots along the last dim, got {x_knots.flatten()[:8].tolist()}..."
        )
    dt = torch.promote_types(torch.promote_types(x_knots.dtype, y_knots.dtype), x.dtype)
    k, q = x_knots.shape[-1], x.shape[-1]
    xk = x_knots.to(dt).expand(*lead, k)
    yk = y_knots.to(dt).expand(*lead, k)
    return _pchip(xk, yk, x.to(dt).expand(*lead, q))


# ------------------------------------------------------------------------------------------------ joint histogram
def _resolve_reference(reference: object, frames: int) -> int:
    if reference is None:
        return frames // 2
    return check_int(reference, "reference", minimum=-frames, maximum=frames - 1) % frames


def _joint_levels(x: torch.Tensor) -> torch.Tensor:
    """Nearest of the 256 levels, the rounding of :func:`~torchhdr.imf.histogram.level_histograms`."""
    work = torch.float64 if x.dtype == torch.float64 else torch.float32
    return torch.mul(x.to(work), _JOINT - 1).add_(0.5).to(torch.int32)


def _joint_index(frames: torch.Tensor, ref: torch.Tensor, valid: torch.Tensor | None) -> tuple[torch.Tensor, int]:
    """Per-pixel flat joint-histogram cell ``(row, level_n, level_ref)`` of ``(B, M, C, H, W)`` frames against a
    ``(B, 1, C, H, W)`` reference; invalid pixels go to the dump cell ``rows * 256^2`` (returned as well)."""
    b, m, c = frames.shape[:3]
    rows = b * m * c
    dump = rows * _JOINT * _JOINT
    idx_dtype = torch.int32 if dump < 2**31 - 1 else torch.int64
    fx = _joint_levels(frames).to(idx_dtype)
    fy = _joint_levels(ref).to(idx_dtype)
    row = torch.arange(rows, device=frames.device, dtype=idx_dtype).reshape(b, m, c, 1, 1)
    idx = (row * _JOINT + fx).mul_(_JOINT).add_(fy)
    if valid is not None:
        idx = torch.where(valid, idx, torch.full((), dump, dtype=idx_dtype, device=idx.device))
    return idx, dump


def joint_histograms(
    images: torch.Tensor, mask: torch.Tensor | None = None, *, reference: int | None = None
) -> torch.Tensor:
    """Joint histograms of every frame against the reference frame, per stack and channel.

    ``(B, N, C, H, W)[, mask] -> (B, N, C, 256, 256)`` LONG counts: ``J[b, n, c, i, j]`` = number of pixels ``p``
    with frame ``n`` at level ``i`` and the reference at level ``j`` (nearest of the levels ``k / 255``, the rounding
    of :func:`~torchhdr.imf.histogram.level_histograms`). One ``bincount`` over all pairs, never ``bins x pixels``
    memory. A pixel counts for the pair ``(n, reference)`` where ``mask`` is True in both frames.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``) (already aligned).
        mask: optional bool ``(B, N, 1, H, W)`` (or broadcastable to ``(B, N, C, H, W)``), True = valid pixel.
        reference: reference frame index (negative counts from the end); ``None`` = middle frame ``N // 2``.

    Returns:
        counts ``(B, N, C, 256, 256)`` (int64); the reference's own histogram is diagonal.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack or mask.
        DeviceError: mask on another device.
        ConfigError: bad ``reference``.

    Example:
        >>> x = torch.tensor([0.0, 1.0]).reshape(1, 1, 1, 1, 2).expand(1, 2, 1, 1, 2)
        >>> j = joint_histograms(x)
        >>> j.shape, int(j[0, 0, 0, 0, 0]), int(j[0, 0, 0, 255, 255])
        (torch.Size([1, 2, 1, 256, 256]), 1, 1)
    """
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n, c, h, w = images.shape
    ref = _resolve_reference(reference, n)
    valid = None
    if mask is not None:
        check_mask(mask, images.shape)
        check_same_device("images", images, "mask", mask)
        valid = (mask & mask[:, ref : ref + 1]).expand(b, n, c, h, w)
    idx, dump = _joint_index(images, images[:, ref : ref + 1], valid)
    counts = torch.bincount(idx.reshape(-1), minlength=dump + 1)[:dump]
    return counts.reshape(b, n, c, _JOINT, _JOINT)


# ---------------------------------------------------------------------------------------------------- mean shift
class _WindowSums:
    """Sums of ``h``, ``h y`` and ``h y^2`` of 1-D histograms ``(R, Y)`` over index windows, by prefix sums: a flat
    window costs O(1) per query instead of O(Y)."""

    def __init__(self, hist: torch.Tensor) -> None:
        ny = hist.shape[-1]
        self.scale = ny - 1
        yj = torch.linspace(0.0, 1.0, ny, dtype=hist.dtype, device=hist.device)
        zero = hist.new_zeros(hist.shape[0], 1)
        self.p0 = torch.cat([zero, hist.cumsum(-1)], dim=-1)
        self.p1 = torch.cat([zero, (hist * yj).cumsum(-1)], dim=-1)
        self.p2 = torch.cat([zero, (hist * yj * yj).cumsum(-1)], dim=-1)

    def __call__(self, m: torch.Tensor, radius: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Window sums over the levels ``y_j`` with ``|y_j - m| <= radius``, for centres ``m`` ``(R, S)``."""
        eps = 1e-9  # levels exactly on the window edge count, as ``|y_j - m| <= radius`` does
        lo = torch.ceil((m - radius) * self.scale - eps).clamp(0, self.scale).long()
        hi = (torch.floor((m + radius) * self.scale + eps).clamp(-1, self.scale) + 1).long()
        hi = torch.maximum(hi, lo)
        out = []
        for p in (self.p0, self.p1, self.p2):
            out.append(p.gather(-1, hi) - p.gather(-1, lo))
        return out[0], out[1], out[2]


def _mean_shift_1d(hist: torch.Tensor, bandwidth: float, kernel: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Dominant mode of each row's 1-D histogram ``(R, Y)`` over ``y_j = j / (Y - 1)`` -> (mode, density) ``(R,)``.

    Flat kernel: window sums by prefix sums (O(R S) per step); Gaussian: dense ``(R, S, Y)`` kernel sums."""
    ny = hist.shape[-1]
    yj = torch.linspace(0.0, 1.0, ny, dtype=hist.dtype, device=hist.device)
    n_seeds = math.floor(1.0 / bandwidth) + 2  # seed spacing < bandwidth: every value is in some window
    m = torch.linspace(0.0, 1.0, n_seeds, dtype=hist.dtype, device=hist.device).expand(hist.shape[0], n_seeds)
    sums = _WindowSums(hist)

    def safe_div(num: torch.Tensor, den: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
        return torch.where(den > 0, num / torch.where(den > 0, den, torch.ones_like(den)), fallback)

    if kernel == "flat":
        for _ in range(_MS_ITERS):
            s0, s1, _ = sums(m, bandwidth)
            m = safe_div(s1, s0, m)
        s0, s1, s2 = sums(m, bandwidth)
        # the flat kernel's mean shift climbs the Epanechnikov density: sum of h (1 - (y - m)^2 / bw^2) in the window
        dens = s0 - (s2 - 2 * m * s1 + m * m * s0) / bandwidth**2
    else:
        hy = (hist * yj).unsqueeze(1)  # (R, 1, Y)
        h1 = hist.unsqueeze(1)
        for _ in range(_MS_ITERS):
            k = torch.exp((yj - m.unsqueeze(-1)).square_().mul_(-0.5 / bandwidth**2))  # (R, S, Y)
            m = safe_div((k * hy).sum(-1), (k * h1).sum(-1), m)
        dens = (h1 * torch.exp(-0.5 * (yj - m.unsqueeze(-1)).square() / bandwidth**2)).sum(-1)
    best = dens.argmax(dim=-1, keepdim=True)
    mode = m.gather(-1, best)
    # refinement: a few steps with a narrower window from the chosen mode, so that a neighbouring cluster within
    # the bandwidth does not pull the mode off its peak
    for _ in range(_REFINE_ITERS):
        s0, s1, _ = sums(mode, bandwidth * _REFINE_FACTOR)
        mode = safe_div(s1, s0, mode)
    return mode[:, 0], dens.gather(-1, best)[:, 0]


def _check_bins(bins: object) -> int:
    return check_int(bins, "bins", minimum=2, maximum=_JOINT)


def _check_bandwidth(bandwidth: object) -> float:
    v = check_positive(bandwidth, "bandwidth")
    if v > 1:
        raise ConfigError(f"bandwidth: expected a number in (0, 1] (intensity units), got {bandwidth!r}")
    return v


def _check_threshold(threshold: object) -> float:
    v = check_positive(threshold, "threshold")
    if v >= 1:
        raise ConfigError(f"threshold: expected a number in (0, 1) (intensity units), got {threshold!r}")
    return v


def histogram_modes(
    joint: torch.Tensor, *, bins: int = 64, bandwidth: float = 0.15, kernel: str = "flat", exclude_clipped: bool = True
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Dominant mode of y in each x bin of joint histograms, by mean shift (Badki et al. 2015, step 2).

    ``(..., X, Y) -> x, y, support``, each ``(..., bins)``. The ``X`` x-levels (``i / (X - 1)``) are grouped into
    ``bins`` consecutive bins; for each bin the 1-D histogram of y (levels ``j / (Y - 1)``) of its pixels is
    climbed by mean shift from ``floor(1 / bandwidth) + 2`` evenly spaced seeds (``30`` fixed iterations), the
    mode of largest kernel density is kept and refined by 10 flat-window steps of radius ``bandwidth / 4``. ``x`` is
    the mean x-level of the bin's pixels within ``bandwidth`` of that mode, ``support`` their number. All bins, rows
    and batch dims at once; flat windows are summed by prefix sums (``O(bins x seeds)`` per step).

    Args:
        joint: non-negative counts ``(..., X, Y)``, ``X >= bins``, ``Y >= 2`` (e.g. :func:`joint_histograms`).
        bins: number of x bins (2..256), at most ``X``.
        bandwidth: mean-shift bandwidth in intensity units, in (0, 1]; 0.15 as in the paper. Flat kernel: window
            radius; Gaussian: standard deviation.
        kernel: ``"flat"`` (mean of the values within ``bandwidth``; the mode maximises the Epanechnikov density) or
            ``"gaussian"``.
        exclude_clipped: leave out the first and last x-level (clipped x values, which stand for a range of y).

    Returns:
        ``(x, y, support)``: mode positions ``(..., bins)`` in [0, 1] (float64; ``x`` is the bin centre where the
        bin is empty) and the support counts (float64, 0 for empty bins).

    Raises:
        DTypeError / ShapeError / ValueRangeError: bad ``joint``.
        ConfigError: bad ``bins``, ``bandwidth`` or ``kernel``.

    References:
        A. Badki, N. K. Kalantari, P. Sen, "Robust Radiometric Calibration for Dynamic Scenes in the Wild",
        ICCP 2015 (seed 001, section 3.2); D. Comaniciu and P. Meer, "Mean shift: a robust approach toward feature
        space analysis", IEEE TPAMI 24(5), 2002.

    Example:
        >>> j = torch.zeros(256, 256)
        >>> j[100, 180] = 50; j[100, 20] = 10  # bin of x = 100/255: a big cluster at y = 180/255, a small one
        >>> x, y, s = histogram_modes(j, bins=64)
        >>> round(float(y[25]) * 255), round(float(x[25]) * 255), int(s[25])
        (180, 100, 50)
    """
    check_tensor(joint, "joint")
    bins = _check_bins(bins)
    bandwidth = _check_bandwidth(bandwidth)
    check_choice(kernel, "kernel", KERNELS)
    if joint.dim() < 2 or joint.shape[-2] < bins or joint.shape[-1] < 2:
        raise ShapeError(
            f"joint: expected counts (..., X, Y) with X >= bins = {bins} and Y >= 2, got {tuple(joint.shape)}"
        )
    check_values(joint, "joint", 0.0)
    lead, nx, ny = joint.shape[:-2], joint.shape[-2], joint.shape[-1]
    jf = joint.to(torch.float64).reshape(-1, nx, ny)
    if exclude_clipped:
        keep = torch.ones(nx, dtype=torch.float64, device=jf.device)
        keep[0] = 0
        keep[-1] = 0
        jf = jf * keep[:, None]
    rows = jf.shape[0]
    group = torch.arange(nx, device=jf.device) * bins // nx  # x-level -> bin
    per_bin = torch.zeros(rows, bins, ny, dtype=torch.float64, device=jf.device).index_add_(1, group, jf)
    mode, _ = _mean_shift_1d(per_bin.reshape(rows * bins, ny), bandwidth, kernel)
    mode = mode.reshape(rows, bins)
    # pixels within the bandwidth of their bin's mode: support and mean x-level
    yj = torch.linspace(0.0, 1.0, ny, dtype=torch.float64, device=jf.device)
    near = ((yj - mode.gather(1, group.expand(rows, nx)).unsqueeze(-1)).abs() <= bandwidth).to(torch.float64)
    w = (jf * near).sum(-1)  # (rows, X)
    xi = torch.linspace(0.0, 1.0, nx, dtype=torch.float64, device=jf.device)
    support = torch.zeros(rows, bins, dtype=torch.float64, device=jf.device).index_add_(1, group, w)
    sx = torch.zeros(rows, bins, dtype=torch.float64, device=jf.device).index_add_(1, group, w * xi)
    centre = torch.zeros(bins, dtype=torch.float64, device=jf.device).index_add_(0, group, xi)
    centre = centre / torch.bincount(group, minlength=bins).to(torch.float64)
    x = torch.where(support > 0, sx / support.clamp_min(1e-300), centre)
    return x.reshape(*lead, bins), mode.reshape(*lead, bins), support.reshape(*lead, bins)


# --------------------------------------------------------------------------------------------------------- RANSAC
def _uniforms(generator: torch.Generator | int | None, shape: tuple[int, ...], device: torch.device) -> torch.Tensor:
    if isinstance(generator, torch.Generator):
        return torch.rand(shape, generator=generator, device=generator.device, dtype=torch.float64).to(device)
    return torch.rand(shape, generator=generator, dtype=torch.float64).to(device)


def _make_generator(generator: object) -> torch.Generator | None:
    if generator is None or isinstance(generator, torch.Generator):
        return generator
    seed = check_int(generator, "generator", minimum=0)
    return torch.Generator().manual_seed(seed)


def _check_generator(generator: object) -> None:
    if generator is None or isinstance(generator, torch.Generator):
        return
    if isinstance(generator, bool) or not isinstance(generator, int) or generator < 0:
        raise ConfigError(f"generator: expected a torch.Generator, an int seed >= 0 or None, got {generator!r}")


def ransac_monotone_spline(
    x: torch.Tensor,
    y: torch.Tensor,
    valid: torch.Tensor | None = None,
    weights: torch.Tensor | None = None,
    *,
    threshold: float = 0.05,
    iterations: int = 500,
    generator: torch.Generator | int | None = 0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """RANSAC fit of a monotone cubic Hermite spline through ``(0, 0)``, ``(1, 1)`` and 1-4 of the points.

    ``(..., M) x, y[, valid][, weights] -> lut (..., 1024), inliers (..., M), found (...)`` (Badki et al. 2015,
    step 2, after
    Hu et al. 2013). Per row, ``k = clamp(ceil(4 * span), 1, 4)`` control points, ``span`` = the x range of the
    valid points. Each hypothesis draws ``k`` valid points at random; it is kept only if they are distinct, lie
    strictly inside ``(0, 1)`` in x, are non-decreasing in y (monotone) and well separated (consecutive x at least
    ``span / (4 k)`` apart). Its spline is :func:`monotone_hermite` through ``(0, 0)``, the points and ``(1, 1)``; its
    score is the weighted count of the valid points within ``threshold`` (vertically) of it, each counted with the
    MSAC credit ``1 - (r / threshold)^2`` of its residual ``r`` (Torr & Zisserman 2000), so that of two hypotheses
    with the same inliers the closer one wins; with unit weights and a hard count this is the paper's inlier
    percentage. All hypotheses of all rows are evaluated as tensors (chunked for memory). The same
    random draws serve every row, so a row's fit does not depend on the other rows of the batch.

    Args:
        x, y: points ``(..., M)`` in [0, 1], floating point.
        valid: optional bool ``(..., M)``, True = usable point.
        weights: optional non-negative weights ``(..., M)`` of the points in the score (e.g. the pixel support of
            each mode, as :func:`imf_robust` uses); ``None`` = 1 each.
        threshold: inlier distance in intensity units, in (0, 1); 0.05 as in the paper.
        iterations: hypotheses per row (>= 1).
        generator: a ``torch.Generator`` (draws on its device, then moved), an int seed of a fresh CPU generator
            (default 0: reproducible), or ``None`` (torch's global generator).

    Returns:
        ``(lut, inliers, found)``: the best spline sampled at ``i / 1023`` ``(..., 1024)`` (float64, non-decreasing,
        from 0 to 1), the valid points within ``threshold`` of it ``(..., M)`` bool, and whether a valid hypothesis
        existed ``(...)`` bool (if not, ``lut`` is the identity and no point is an inlier).

    Raises:
        DTypeError / ShapeError / ValueRangeError: bad points or mask.
        ConfigError: bad ``threshold``, ``iterations`` or ``generator``.

    References:
        A. Badki, N. K. Kalantari, P. Sen, ICCP 2015 (seed 001, section 3.2); Y. Hu, R. Wang, K. Zhang, Y. Gao,
        "Exposure stacks of live scenes with hand-held cameras", ECCV 2012 (spline RANSAC for IMFs);
        M. A. Fischler and R. C. Bolles, "Random sample consensus", CACM 24(6), 1981; P. H. S. Torr and
        A. Zisserman, "MLESAC: a new robust estimator ...", CVIU 78(1), 2000 (the MSAC score).

    Example:
        >>> xs = torch.linspace(0.05, 0.95, 30)
        >>> ys = xs.sqrt()
        >>> ys[5:9] = 0.95  # four gross outliers
        >>> lut, inl, found = ransac_monotone_spline(xs, ys)
        >>> bool(found), int(inl.sum()), bool(inl[5:9].any())
        (True, 26, False)
    """
    check_float(x, "x")
    check_float(y, "y")
    if x.dim() < 1 or x.shape != y.shape:
        raise ShapeError(f"x, y: expected one shape (..., M), got {tuple(x.shape)} and {tuple(y.shape)}")
    check_same_device("x", x, "y", y)
    if valid is not None:
        check_tensor(valid, "valid")
        if valid.dtype != torch.bool or valid.shape != x.shape:
            raise ShapeError(
                f"valid: expected a bool tensor of shape {tuple(x.shape)}, got {valid.dtype} {tuple(valid.shape)}"
            )
        check_same_device("x", x, "valid", valid)
    if weights is not None:
        check_float(weights, "weights")
        if weights.shape != x.shape:
            raise ShapeError(f"weights: expected shape {tuple(x.shape)}, got {tuple(weights.shape)}")
        check_same_device("x", x, "weights", weights)
        check_values(weights, "weights", 0.0)
    check_values(x, "x", 0.0, 1.0)
    check_values(y, "y", 0.0, 1.0)
    threshold = _check_threshold(threshold)
    iterations = check_int(iterations, "iterations", minimum=1)
    _check_generator(generator)
    lead, m = x.shape[:-1], x.shape[-1]
    v = torch.ones_like(x, dtype=torch.bool) if valid is None else valid
    wt = torch.ones_like(x, dtype=torch.float64) if weights is None else weights.double()
    lut, inl, found = _ransac(x.reshape(-1, m).double(), y.reshape(-1, m).double(), v.reshape(-1, m),
                              wt.reshape(-1, m), threshold, iterations, _make_generator(generator))
    return lut.reshape(*lead, _SPLINE_LUT), inl.reshape(*lead, m), found.reshape(lead)


def _ransac(
    x: torch.Tensor, y: torch.Tensor, valid: torch.Tensor, weight: torch.Tensor, threshold: float, iterations: int,
    generator: torch.Generator | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unchecked RANSAC over rows ``(R, M)`` (float64) -> lut ``(R, 1024)``, inliers ``(R, M)``, found ``(R,)``."""
    r, m = x.shape
    weight = torch.where(valid, weight, torch.zeros_like(weight))
    dev = x.device
    big = torch.tensor(2.0, dtype=x.dtype, device=dev)
    n_valid = valid.sum(-1)  # (R,)
    span = (torch.where(valid, x, -big).amax(-1) - torch.where(valid, x, big).amin(-1)).clamp_min(0.0)
    k_row = torch.ceil(span * _MAX_KNOTS - 1e-9).clamp(1, _MAX_KNOTS).long()
    csum = valid.long().cumsum(-1).contiguous()  # rank -> index of the rank-th valid point by searchsorted
    grid = torch.linspace(0.0, 1.0, _SPLINE_LUT, dtype=x.dtype, device=dev)
    best_score = torch.full((r,), -1.0, dtype=x.dtype, device=dev)
    best_lut = grid.expand(r, _SPLINE_LUT).clone()
    zeros = torch.zeros(r, 1, 1, dtype=x.dtype, device=dev)
    ones = torch.ones(r, 1, 1, dtype=x.dtype, device=dev)
    chunk = max(1, _RANSAC_CHUNK // max(1, r * m))
    for k in range(1, _MAX_KNOTS + 1):
        draws = _uniforms(generator, (iterations, k), dev)  # shared by every row
        use_k = k_row == k
        for s in range(0, iterations, chunk):
            u = draws[s : s + chunk]  # (T, k)
            t = u.shape[0]
            rank = torch.floor(u.unsqueeze(0) * n_valid.reshape(r, 1, 1)).long()  # (R, T, k)
            rank = torch.minimum(rank, (n_valid - 1).clamp_min(0).reshape(r, 1, 1))
            idx = torch.searchsorted(csum, (rank + 1).reshape(r, t * k)).clamp(max=m - 1).reshape(r, t, k)
            kx = x.gather(1, idx.reshape(r, -1)).reshape(r, t, k)
            ky = y.gather(1, idx.reshape(r, -1)).reshape(r, t, k)
            kx, order = kx.sort(dim=-1)
            ky = ky.gather(-1, order)
            ok = (n_valid >= k).reshape(r, 1) & (kx[..., 0] > 0) & (kx[..., -1] < 1)
            if k > 1:
                sep = (span / (4 * k)).clamp_min(1e-6).reshape(r, 1, 1)
                ok = ok & (kx.diff(dim=-1) >= sep).all(-1) & (ky.diff(dim=-1) >= 0).all(-1)
            xk = torch.cat([zeros.expand(r, t, 1), kx, ones.expand(r, t, 1)], dim=-1)
            yk = torch.cat([zeros.expand(r, t, 1), ky, ones.expand(r, t, 1)], dim=-1)
            safe = torch.linspace(0.0, 1.0, k + 2, dtype=x.dtype, device=dev)
            xk = torch.where(ok.unsqueeze(-1), xk, safe)
            yk = torch.where(ok.unsqueeze(-1), yk, safe)
            fit = _pchip(xk, yk, x.unsqueeze(1).expand(r, t, m))
            res = (y.unsqueeze(1) - fit).abs()
            inl = (res <= threshold) & valid.unsqueeze(1)
            # MSAC: truncated quadratic credit, 1 at the spline falling to 0 at the threshold
            credit = torch.where(inl, 1 - (res / threshold).square(), torch.zeros_like(res))
            score = (weight.unsqueeze(1) * credit).sum(-1)
            score = torch.where(ok & use_k.reshape(r, 1), score, torch.full_like(score, -1.0))
            sc, j = score.max(dim=-1)  # first best on ties: deterministic
            better = sc > best_score
            jx = xk.gather(1, j.reshape(r, 1, 1).expand(r, 1, k + 2))[:, 0]
            jy = yk.gather(1, j.reshape(r, 1, 1).expand(r, 1, k + 2))[:, 0]
            lut = _pchip(jx, jy, grid.expand(r, _SPLINE_LUT))
            best_lut = torch.where(better.unsqueeze(-1), lut, best_lut)
            best_score = torch.where(better, sc, best_score)
    found = best_score >= 0
    fit = _lut_eval(best_lut, x)
    inliers = ((y - fit).abs() <= threshold) & valid & found.unsqueeze(-1)
    return torch.cummax(best_lut, dim=-1).values.clamp(0.0, 1.0), inliers, found


def _lut_eval(lut: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Linear interpolation of LUTs ``(R, L)`` on ``i / (L - 1)`` at ``x`` ``(R, Q)`` in [0, 1]."""
    n = lut.shape[-1]
    pos = x.clamp(0.0, 1.0) * (n - 1)
    lo = pos.floor().clamp(0, n - 2)
    frac = pos - lo
    i = lo.long()
    a, b = lut.gather(-1, i), lut.gather(-1, i + 1)
    return a + frac * (b - a)


# ------------------------------------------------------------------------------------------------------- warping
def _check_homography(homography: torch.Tensor, b: int, n: int) -> None:
    check_float(homography, "homography")
    if tuple(homography.shape) != (b, n, 3, 3):
        raise ShapeError(f"homography: expected (B, N, 3, 3) = ({b}, {n}, 3, 3), got {tuple(homography.shape)}")
    check_values(homography, "homography")


def _warp_frames(
    frames: torch.Tensor, mask: torch.Tensor | None, homography: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Frames ``(B, M, C, H, W)`` resampled on the reference grid, ``out(p) = frame(H p)`` (bilinear), and the
    validity ``(B, M, Cm, H, W)``: ``H p`` inside the frame (and in front of it) and, with a mask, the mask True at
    all of its bilinear neighbours."""
    b, m, c, h, w = frames.shape
    work = torch.float64 if frames.dtype == torch.float64 else torch.float32
    ys, xs = torch.meshgrid(torch.arange(h, dtype=work, device=frames.device),
                            torch.arange(w, dtype=work, device=frames.device), indexing="ij")
    pts = torch.stack([xs, ys, torch.ones_like(xs)], dim=-1).reshape(1, 1, h * w, 3)
    q = pts @ homography.to(work).transpose(-1, -2)  # (B, M, HW, 3)
    z = q[..., 2]
    front = z > torch.finfo(work).eps
    zs = torch.where(front, z, torch.ones_like(z))
    px, py = q[..., 0] / zs, q[..., 1] / zs
    tol = 1e-6
    inside = front & (px >= -tol) & (px <= w - 1 + tol) & (py >= -tol) & (py <= h - 1 + tol)
    gx = torch.where(inside, px, torch.zeros_like(px)) * (2.0 / max(w - 1, 1)) - (1.0 if w > 1 else 0.0)
    gy = torch.where(inside, py, torch.zeros_like(py)) * (2.0 / max(h - 1, 1)) - (1.0 if h > 1 else 0.0)
    grid = torch.stack([gx, gy], dim=-1).reshape(b * m, h, w, 2)
    warped = F.grid_sample(frames.reshape(b * m, c, h, w).to(work), grid, mode="bilinear",
                           padding_mode="border", align_corners=True)
    warped = warped.clamp(0.0, 1.0).to(frames.dtype).reshape(b, m, c, h, w)
    valid = inside.reshape(b, m, 1, h, w)
    if mask is not None:
        cm = mask.shape[2]
        mw = F.grid_sample(mask.expand(b, m, cm, h, w).reshape(b * m, cm, h, w).to(work), grid, mode="bilinear",
                           padding_mode="border", align_corners=True)
        valid = valid & (mw.reshape(b, m, cm, h, w) >= 1 - 1e-4)
    return warped, valid


# ----------------------------------------------------------------------------------------------------------- op
def _check_args(reference, levels, bins, bandwidth, kernel, threshold, ransac_iterations, generator) -> None:
    if reference is not None and (isinstance(reference, bool) or not isinstance(reference, int)):
        raise ConfigError(f"reference: expected an int frame index or None, got {reference!r}")
    check_int(levels, "levels", minimum=2)
    _check_bins(bins)
    _check_bandwidth(bandwidth)
    check_choice(kernel, "kernel", KERNELS)
    _check_threshold(threshold)
    check_int(ransac_iterations, "ransac_iterations", minimum=1)
    _check_generator(generator)


def imf_robust(
    images: torch.Tensor,
    mask: torch.Tensor | None = None,
    homography: torch.Tensor | None = None,
    *,
    reference: int | None = None,
    levels: int = 256,
    bins: int = 64,
    bandwidth: float = 0.15,
    kernel: str = "flat",
    threshold: float = 0.05,
    ransac_iterations: int = 500,
    generator: torch.Generator | int | None = 0,
) -> torch.Tensor:
    """Intensity mapping functions to the reference frame, robust to large scene motion (Badki et al. 2015).

    ``(B, N, C, H, W)[, mask (B, N, 1, H, W)][, homography (B, N, 3, 3)] -> (B, N, C, L)`` LUTs with the layout and
    meaning of :func:`~torchhdr.imf.histogram.imf_histogram`: ``tau[b, n, c]`` maps frame ``n``'s values (levels
    ``z_i = i / (L - 1)``) to the reference's, non-decreasing, identity for the reference frame; apply with
    :func:`~torchhdr.imf.histogram.apply_imf`. A drop-in replacement for ``imf_histogram`` on dynamic scenes.

    Per stack, frame ``n != reference`` and channel (see the module docstring for the details): warp frame ``n`` by
    ``homography`` (optional); joint histogram of ``(I_n, I_ref)`` (:func:`joint_histograms`); per x bin the dominant
    mode by mean shift (:func:`histogram_modes`, darker frame of the pair on the x axis, clipped x values left out);
    RANSAC of monotone Hermite splines through the modes, weighted by their pixel support
    (:func:`ransac_monotone_spline`); the pixels whose pair lies within ``threshold`` of the spline (where no inlier
    mode is near: within the monotone band between the neighbouring inlier modes) are the inliers; ``tau`` =
    histogram specification (:func:`~torchhdr.imf.histogram.match_histograms`) over the inlier pixels, the same
    pixels in both frames. Where RANSAC finds no valid hypothesis (too few valid modes) all valid pixels are used (plain histogram
    specification). Levels that no inlier pixel of frame ``n`` takes carry no information (as for
    ``imf_histogram``: they map to the ends of the inliers' reference range).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``), frames in any order.
        mask: optional bool ``(B, N, 1, H, W)`` (or broadcastable to ``(B, N, C, H, W)``), True = valid pixel, in
            each frame's own pixel grid; a pixel counts for the pair ``(n, reference)`` where it is valid in both.
        homography: optional ``(B, N, 3, 3)`` float, mapping reference pixel coordinates ``(x, y, 1)`` to frame
            ``n``'s (DESIGN.md convention); frame ``n`` is resampled bilinearly at ``H p`` and pixels whose ``H p``
            falls outside frame ``n`` are excluded. The reference frame's entry is ignored (identity).
        reference: index of the reference frame (negative counts from the end); ``None`` = middle frame ``N // 2``.
        levels: number of LUT levels ``L`` (>= 2): 256 for 8-bit data, 65536 for 16-bit.
        bins: x bins of the mode search (2..256); 64 gives modes 4 levels of 8-bit data apart.
        bandwidth: mean-shift bandwidth in intensity units, in (0, 1]; 0.15 as in the paper.
        kernel: mean-shift kernel, ``"flat"`` (radius ``bandwidth``) or ``"gaussian"`` (std ``bandwidth``).
        threshold: inlier distance from the spline in intensity units, in (0, 1); 0.05 as in the paper.
        ransac_iterations: RANSAC hypotheses per stack, frame and channel (>= 1).
        generator: a ``torch.Generator``, an int seed of a fresh CPU generator (default 0: reproducible), or ``None``
            (torch's global generator). The same draws serve every row, so batched results equal per-stack ones.

    Returns:
        ``tau`` ``(B, N, C, L)`` in [0, 1], dtype and device of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack, mask or homography.
        DeviceError: mask or homography on another device.
        ConfigError: a bad parameter.

    References:
        A. Badki, N. K. Kalantari, P. Sen, "Robust Radiometric Calibration for Dynamic Scenes in the Wild",
        ICCP 2015 (seed 001, section 3.2 "Intensity Mapping Functions"); M. D. Grossberg and S. K. Nayar,
        "Determining the camera response from images: What is knowable?", IEEE TPAMI 25(11), 2003 (histogram
        specification); Y. Hu et al., ECCV 2012 (spline RANSAC); D. Comaniciu and P. Meer, TPAMI 2002 (mean shift).

    Example:
        >>> from torchhdr.testing import synthetic_stack
        >>> s = synthetic_stack(frames=3, height=32, width=48, generator=1)
        >>> tau = imf_robust(s.images)
        >>> tau.shape, bool((tau.diff(dim=-1) >= 0).all())
        (torch.Size([1, 3, 3, 256]), True)
        >>> torch.equal(tau[0, 1], torch.linspace(0, 1, 256).expand(3, 256))
        True
    """
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    _check_args(reference, levels, bins, bandwidth, kernel, threshold, ransac_iterations, generator)
    b, n, c, h, w = images.shape
    ref = _resolve_reference(reference, n)
    if mask is not None:
        check_mask(mask, images.shape)
        check_same_device("images", images, "mask", mask)
    if homography is not None:
        check_tensor(homography, "homography")
        check_same_device("images", images, "homography", homography)
        _check_homography(homography, b, n)
    others = [i for i in range(n) if i != ref]
    grid = torch.linspace(0.0, 1.0, levels, dtype=images.dtype, device=images.device)
    tau = grid.expand(b, n, c, levels).clone()
    if not others or b == 0:
        return tau
    m = len(others)
    sel = torch.tensor(others, device=images.device)
    frames = images.index_select(1, sel)
    ref_img = images[:, ref : ref + 1]
    valid = None
    if mask is not None:
        mk = mask.expand(b, n, *mask.shape[2:])
        valid = mk.index_select(1, sel) & mk[:, ref : ref + 1]
    if homography is not None:
        frame_mask = None if mask is None else mk.index_select(1, sel)
        frames, inside = _warp_frames(frames, frame_mask, homography.index_select(1, sel))
        valid = inside if mask is None else inside & mk[:, ref : ref + 1]
    if valid is not None:
        valid = valid.expand(b, m, c, h, w)

    # step 2: joint histogram (row = (b, frame, channel)), x = frame n level, y = reference level
    idx, dump = _joint_index(frames, ref_img, valid)
    rows = b * m * c
    joint = torch.bincount(idx.reshape(-1), minlength=dump + 1)[:dump].reshape(rows, _JOINT, _JOINT)
    jf = joint.to(torch.float64)
    lv = torch.linspace(0.0, 1.0, _JOINT, dtype=torch.float64, device=jf.device)
    mean_n = (jf.sum(-1) * lv).sum(-1)
    mean_r = (jf.sum(-2) * lv).sum(-1)
    n_dark = mean_n <= mean_r  # (rows,): darker frame of the pair goes on the x axis
    oriented = torch.where(n_dark.reshape(rows, 1, 1), joint, joint.transpose(-1, -2))

    # step 3: modes; step 4: RANSAC over the valid modes
    mx, my, support = histogram_modes(oriented, bins=bins, bandwidth=bandwidth, kernel=kernel)
    used = support.sum(-1, keepdim=True)  # pixels within the bandwidth of their bin's mode
    ok = (support >= _MIN_SUPPORT_PIXELS) & (support >= _MIN_SUPPORT_FRACTION * used / bins)
    spline, mode_in, found = _ransac(mx, my, ok, support, threshold, ransac_iterations, _make_generator(generator))

    # step 5: cells of the (oriented) joint histogram within threshold of the spline
    s_at = _lut_eval(spline, lv.expand(rows, _JOINT))  # S at the x levels
    lo, hi = s_at - threshold, s_at + threshold  # (rows, x): the band around the spline
    # x bins without an inlier mode within _SUPPORT_BINS bins: the spline has no support there; by monotonicity the
    # curve lies between the inlier modes on either side, so the band spans their values (0 / 1 past the ends)
    group = torch.arange(_JOINT, device=ok.device) * bins // _JOINT
    left = torch.cummax(torch.where(mode_in, my, torch.zeros_like(my)), dim=-1).values
    right = torch.where(mode_in, my, torch.ones_like(my)).flip(-1).cummin(dim=-1).values.flip(-1)
    pos = torch.arange(bins, device=ok.device).expand(rows, bins)
    far = torch.full_like(pos, 2 * bins)
    left_i = torch.cummax(torch.where(mode_in, pos, -far), dim=-1).values
    right_i = torch.where(mode_in, pos, far).flip(-1).cummin(dim=-1).values.flip(-1)
    unsupported = torch.minimum(pos - left_i, right_i - pos) > _SUPPORT_BINS
    unjudged = unsupported.gather(1, group.expand(rows, _JOINT))  # (rows, x)
    lo = torch.where(unjudged, left.gather(1, group.expand(rows, _JOINT)) - threshold, lo)
    hi = torch.where(unjudged, right.gather(1, group.expand(rows, _JOINT)) + threshold, hi)
    yv = lv.reshape(1, 1, _JOINT)
    band = (yv >= lo.unsqueeze(-1)) & (yv <= hi.unsqueeze(-1))  # (rows, x, y)
    band = band | ~found.reshape(rows, 1, 1)  # no hypothesis: every valid pixel
    band = torch.where(n_dark.reshape(rows, 1, 1), band, band.transpose(-1, -2))  # back to (level_n, level_ref)
    if levels == _JOINT:  # the joint cells are the LUT levels: histograms of the inliers are marginals
        kept = joint * band
        hist_n, hist_r = kept.sum(-1), kept.sum(-2)
    else:
        inlier = torch.cat([band.reshape(-1), band.new_zeros(1)])[idx.long()]
        with value_checks(False):
            hist_n = level_histograms(frames, inlier, levels=levels)
            hist_r = level_histograms(ref_img.expand(b, m, c, h, w), inlier, levels=levels)
    t = match_histograms(hist_n.reshape(b, m, c, levels), hist_r.reshape(b, m, c, levels)).to(images.dtype)
    return tau.index_copy(1, sel, t)


@register_op(
    "imf.robust",
    inputs=("images",),
    outputs=("imf",),
    function=imf_robust,
    optional_inputs=("mask", "homography"),
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class IMFRobust(HDROp):
    """Intensity mapping functions to the reference frame, robust to large motion (Badki et al. 2015).

    ``(B, N, C, H, W)[, mask][, homography] -> (B, N, C, L)``; see :func:`imf_robust` for the arguments.

    Example:
        >>> op = IMFRobust(reference=0, ransac_iterations=100)
        >>> op(torch.rand(2, 3, 3, 8, 8)).shape
        torch.Size([2, 3, 3, 256])
    """

    def __init__(
        self,
        *,
        reference: int | None = None,
        levels: int = 256,
        bins: int = 64,
        bandwidth: float = 0.15,
        kernel: str = "flat",
        threshold: float = 0.05,
        ransac_iterations: int = 500,
        generator: torch.Generator | int | None = 0,
    ) -> None:
        super().__init__()
        _check_args(reference, levels, bins, bandwidth, kernel, threshold, ransac_iterations, generator)
        self._store_config(reference=reference, levels=levels, bins=bins, bandwidth=bandwidth, kernel=kernel,
                           threshold=threshold, ransac_iterations=ransac_iterations, generator=generator)

    def forward(
        self, images: torch.Tensor, mask: torch.Tensor | None = None, homography: torch.Tensor | None = None
    ) -> torch.Tensor:
        return imf_robust(images, mask, homography, **self.get_config())
