"""Intensity mapping functions (IMF) by histogram specification (Grossberg & Nayar 2003).

For two exposures of a static scene, the intensity mapping function ``tau`` sends a pixel value of one frame to the
value the same scene point takes in the other frame. Grossberg & Nayar show that, because ``tau`` is monotone and
both frames see the same radiances, it follows from the two cumulative histograms alone, without any pixel
correspondence: ``tau = C_ref^{-1}(C_n(z))`` (histogram specification).

Discrete model used here (per stack, frame and channel): values are binned to the nearest of the ``L`` levels
``z_i = i / (L - 1)``; the mass of level ``i`` is spread uniformly over ``[i - 1/2, i + 1/2]`` (in level units), which
makes the reference CDF ``F_ref`` continuous and piecewise linear. Level ``k`` of frame ``n`` occupies the quantile
interval ``[C_n(k - 1), C_n(k)]``; it is mapped to the reference value at the MIDDLE of that interval,
``tau_n(z_k) = F_ref^{-1}((C_n(k - 1) + C_n(k)) / 2)``. Thus the reference maps exactly onto itself and a level
holding many reference levels (one level of a short exposure spans several of a longer one) lands at their median.
``tau`` is non-decreasing by construction (a ``cummax`` guards against rounding).
"""

from __future__ import annotations

import itertools

import torch

from ..calibration.response import apply_response
from ..core.checks import (
    check_frames,
    check_int,
    check_mask,
    check_same_device,
    check_tensor,
    check_values,
)
from ..core.numerics import codes_to_float
from ..core.errors import ConfigError, ShapeError
from ..core.registry import HDROp, register_op

__all__ = ["IMFHistogram", "apply_imf", "imf_histogram", "level_histograms", "match_histograms"]


#: CPU block size (values) of the blocked histogram: buffers stay in cache, no stack-sized temporaries.
_CPU_BLOCK = 1 << 18


def _pixels_view(x: torch.Tensor) -> torch.Tensor:
    """(B, N, C, H, W) -> (B, N, C, H*W); a view (also of expanded tensors) when H, W are contiguous."""
    return x.flatten(-2)


def _work_dtype(dtype: torch.dtype) -> torch.dtype:
    """float64 stays float64; float32 and half precision bin in float32."""
    return torch.float64 if dtype == torch.float64 else torch.float32


def _hist_vectorised(x: torch.Tensor, levels: int, valid: torch.Tensor | None) -> torch.Tensor:
    """One ``bincount`` for all rows ``(B, N, C, M)`` -> ``(B, N, C, L)``: row ``r`` owns bins ``[r L, (r + 1) L)``,
    invalid values go to a dump bin ``R L`` that is dropped. Used off the CPU (one kernel, no Python loop)."""
    lead = x.shape[:-1]
    x = x.reshape(-1, x.shape[-1])
    valid = None if valid is None else valid.reshape(x.shape)
    rows = x.shape[0]
    k = torch.mul(x.to(_work_dtype(x.dtype)), levels - 1).add_(0.5).to(torch.int32)  # x in [0, 1]: truncation = floor, round half up
    k = k + torch.arange(rows, device=x.device, dtype=torch.int32).mul_(levels).unsqueeze(1)
    if valid is not None:
        k = torch.where(valid, k, torch.full_like(k, rows * levels))
    counts = torch.bincount(k.reshape(-1), minlength=rows * levels + 1)
    return counts[: rows * levels].reshape(*lead, levels)


def _hist_blocked(x: torch.Tensor, levels: int, valid: torch.Tensor | None) -> torch.Tensor:
    """Same result as :func:`_hist_vectorised`, computed row by row in cache-sized blocks with reused buffers
    (on the CPU the stack-sized temporaries of the one-shot form cost more than the arithmetic). Rows are read
    as views, so expanded (stride-0) inputs are never materialised."""
    lead, m = x.shape[:-1], x.shape[-1]
    x = x.reshape(-1, m) if x.is_contiguous() else x
    out = torch.zeros(*lead, levels, dtype=torch.int64, device=x.device).reshape(-1, levels)
    block = min(_CPU_BLOCK, max(m, 1))
    work = _work_dtype(x.dtype)
    buf_f = torch.empty(block, dtype=work, device=x.device)
    buf_i = torch.empty(block, dtype=torch.int32, device=x.device)
    buf_b = torch.empty(block, dtype=torch.bool, device=x.device)
    for r, ix in enumerate(itertools.product(*(range(d) for d in lead))):
        row = x[r] if x.dim() == 2 else x[ix]
        vrow = None if valid is None else valid[ix]
        for s in range(0, m, block):
            xc = row[s : s + block]
            e = xc.numel()
            f, k = buf_f[:e], buf_i[:e]
            if xc.dtype == work:
                torch.mul(xc, levels - 1, out=f)
            else:  # half precision: scale in float32 (x * 65535 overflows float16)
                f.copy_(xc).mul_(levels - 1)
            f.add_(0.5)
            k.copy_(f)  # truncation = floor for x >= 0
            if vrow is None:
                out[r] += torch.bincount(k, minlength=levels)
            else:
                bad = torch.logical_not(vrow[s : s + block], out=buf_b[:e])
                k.masked_fill_(bad, levels)
                out[r] += torch.bincount(k, minlength=levels + 1)[:levels]
    return out.reshape(*lead, levels)


def _hist_rows(x: torch.Tensor, levels: int, valid: torch.Tensor | None) -> torch.Tensor:
    """Nearest-level histograms of the rows of ``x`` ``(B, N, C, M)`` in [0, 1] -> ``(B, N, C, L)`` int64 counts;
    ``valid``: bool of the same shape (views of expanded tensors welcome) or None."""
    if x.device.type == "cpu":
        return _hist_blocked(x, levels, valid)
    return _hist_vectorised(x, levels, valid)


def level_histograms(images: torch.Tensor, mask: torch.Tensor | None = None, *, levels: int = 256) -> torch.Tensor:
    """Per-frame, per-channel histograms over the ``L`` levels ``z_i = i / (L - 1)`` (nearest level).

    ``(B, N, C, H, W) -> (B, N, C, L)`` LONG counts. A value ``x`` counts for level ``round(x (L - 1))``, so 8-bit
    data with ``L = 256`` (or 16-bit with ``L = 65536``) fall exactly on their own level (ties round up).
    ``bincount`` histograms, never ``bins x pixels`` memory: on the CPU row by row in cache-sized blocks (no
    stack-sized temporaries), elsewhere one ``bincount`` over the whole batch (``O(B N C H W)`` int32 indices).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``).
        mask: optional bool mask broadcastable to ``(B, N, C, H, W)`` (e.g. ``(B, N, 1, H, W)``), True = counted.
        levels: number of levels ``L`` (>= 2).

    Returns:
        counts ``(B, N, C, L)`` (int64) on the device of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack or mask.
        ConfigError: bad ``levels``.

    Example:
        >>> x = torch.tensor([0.0, 0.5, 1.0, 1.0]).reshape(1, 1, 1, 2, 2)
        >>> level_histograms(x, levels=3).tolist()
        [[[[1, 1, 2]]]]
    """
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    levels = check_int(levels, "levels", minimum=2)
    b, n, c, h, w = images.shape
    valid = None
    if mask is not None:
        check_mask(mask, images.shape)
        check_same_device("images", images, "mask", mask)
        valid = _pixels_view(mask.expand(b, n, c, h, w))
    return _hist_rows(_pixels_view(images), levels, valid)


def match_histograms(source: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Histogram specification on level histograms: the monotone map ``tau = F_ref^{-1}(C_src)``.

    ``(..., L), (..., L) -> (..., L)``: for each level ``k`` of the source, the reference value (in [0, 1], level
    grid ``z_i = i / (L - 1)``) at the middle of the source level's quantile interval
    ``[C_src(k - 1), C_src(k)]``, with the reference CDF continuous and piecewise linear (each level's mass uniform
    over its half-level neighbourhood). Non-decreasing in ``k``. Rows where either histogram is empty map by the
    identity (no information; never NaN).

    Args:
        source: non-negative counts ``(..., L)`` (any real or integer dtype).
        reference: non-negative counts of the same shape.

    Returns:
        ``tau`` ``(..., L)`` float64 in [0, 1].

    Raises:
        ShapeError: shapes differ or ``L < 2``.
        ValueRangeError: negative or non-finite counts.

    References:
        M. D. Grossberg and S. K. Nayar, "Determining the camera response from images: What is knowable?",
        IEEE TPAMI 25(11), 2003 (tau from histogram specification); seed 001 (section on IMFs), seed 002 (3.3.1).

    Example:
        >>> h = torch.tensor([1.0, 2.0, 1.0, 4.0])
        >>> match_histograms(h, h).mul(3).tolist()
        [0.0, 1.0, 2.0, 3.0]
    """
    check_tensor(source, "source")
    check_tensor(reference, "reference")
    if source.shape != reference.shape or source.dim() < 1 or source.shape[-1] < 2:
        raise ShapeError(
            f"source, reference: expected two histograms of one shape (..., L) with L >= 2, "
            f"got {tuple(source.shape)} and {tuple(reference.shape)}"
        )
    check_values(source, "source", 0.0)
    check_values(reference, "reference", 0.0)
    n_levels = source.shape[-1]
    src = source.to(torch.float64)
    ref = reference.to(torch.float64)
    tot_s = src.sum(-1, keepdim=True)
    tot_r = ref.sum(-1, keepdim=True)
    ok = (tot_s > 0) & (tot_r > 0)
    one = torch.ones_like(tot_s)
    # quantile at the middle of each source level's interval
    u = (src.cumsum(-1) - 0.5 * src) / torch.where(tot_s > 0, tot_s, one)
    p_ref = ref / torch.where(tot_r > 0, tot_r, one)
    c_ref = ref.cumsum(-1) / torch.where(tot_r > 0, tot_r, one)
    # u = 0 (empty low source levels) must land at the start of the reference's support, not at level 0
    u = u.clamp(min=torch.finfo(torch.float64).tiny, max=1.0).contiguous()
    j = torch.searchsorted(c_ref.contiguous(), u, side="left").clamp(max=n_levels - 1)
    c_prev = torch.where(j > 0, torch.gather(c_ref, -1, (j - 1).clamp(min=0)), torch.zeros_like(u))
    p_j = torch.gather(p_ref, -1, j)
    has = p_j > 0
    frac = torch.where(has, (u - c_prev) / torch.where(has, p_j, torch.ones_like(p_j)), torch.full_like(u, 0.5))
    x = j.to(torch.float64) - 0.5 + frac.clamp(0.0, 1.0)
    tau = (x / (n_levels - 1)).clamp(0.0, 1.0)
    tau = torch.cummax(tau, dim=-1).values
    grid = torch.linspace(0.0, 1.0, n_levels, dtype=torch.float64, device=tau.device)
    return torch.where(ok, tau, grid.expand_as(tau))


def _resolve_reference(reference: int | None, frames: int) -> int:
    if reference is None:
        return frames // 2
    return check_int(reference, "reference", minimum=-frames, maximum=frames - 1) % frames


def imf_histogram(
    images: torch.Tensor, mask: torch.Tensor | None = None, *, reference: int | None = None, levels: int = 256
) -> torch.Tensor:
    """Intensity mapping functions of every frame to the reference frame by histogram specification.

    ``(B, N, C, H, W)[, mask (B, N, 1, H, W)] -> (B, N, C, L)`` LUTs: ``tau[b, n, c]`` maps values of frame ``n``
    (at the levels ``z_i = i / (L - 1)``) to the values the same scene points take in the reference frame,
    ``tau_n = C_ref^{-1}(C_n)`` (Grossberg & Nayar 2003), per stack and channel; see :func:`match_histograms` for the
    discrete form. Non-decreasing; ``tau[:, reference]`` is the identity. Apply with :func:`apply_imf`.

    The frames must show the same scene content (aligned, static, or with the moving / invalid parts masked out):
    a pixel counts for the pair ``(n, reference)`` only where ``mask`` is True in BOTH frames, so that the two
    histograms are taken over the same scene points. Levels beyond a frame's unsaturated range carry no
    information: a saturated spike maps to the median reference value of the saturated pixels.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``), frames in any order.
        mask: optional bool ``(B, N, 1, H, W)`` (or broadcastable to ``(B, N, C, H, W)``), True = valid pixel.
        reference: index of the reference frame (negative counts from the end); ``None`` = middle frame ``N // 2``.
        levels: number of LUT levels ``L`` (>= 2): 256 for 8-bit data, 65536 for 16-bit.

    Returns:
        ``tau`` ``(B, N, C, L)`` in [0, 1], dtype and device of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack or mask.
        DeviceError: mask on another device.
        ConfigError: bad ``reference`` or ``levels``.

    References:
        M. D. Grossberg and S. K. Nayar, "Determining the camera response from images: What is knowable?",
        IEEE TPAMI 25(11), 2003; seed 001 (IMFs by histogram specification), seed 002 (section 3.3.1).

    Example:
        >>> z = torch.linspace(0, 1, 64).reshape(1, 1, 1, 8, 8)
        >>> stack = torch.cat([z.pow(2), z, z.sqrt()], dim=1).expand(1, 3, 3, 8, 8)
        >>> tau = imf_histogram(stack)
        >>> tau.shape
        torch.Size([1, 3, 3, 256])
        >>> bool((tau.diff(dim=-1) >= 0).all())
        True
    """
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    levels = check_int(levels, "levels", minimum=2)
    b, n, c, h, w = images.shape
    ref = _resolve_reference(reference, n)
    if mask is None:
        hist = _hist_rows(_pixels_view(images), levels, None)
        hist_ref = hist[:, ref : ref + 1].expand(b, n, c, levels)
    else:
        check_mask(mask, images.shape)
        check_same_device("images", images, "mask", mask)
        # a pixel counts for the pair (n, ref) where it is valid in BOTH frames: same scene points in both histograms
        pair = _pixels_view((mask & mask[:, ref : ref + 1]).expand(b, n, c, h, w))
        hist = _hist_rows(_pixels_view(images), levels, pair)
        hist_ref = _hist_rows(_pixels_view(images[:, ref : ref + 1].expand(b, n, c, h, w)), levels, pair)
    tau = match_histograms(hist, hist_ref).to(images.dtype)
    grid = torch.linspace(0.0, 1.0, levels, dtype=images.dtype, device=tau.device)
    is_ref = (torch.arange(n, device=tau.device) == ref).reshape(1, n, 1, 1)
    return torch.where(is_ref, grid, tau)


def apply_imf(lut: torch.Tensor, images: torch.Tensor) -> torch.Tensor:
    """Map each frame through its intensity mapping function (linear interpolation between LUT levels).

    ``(B, N, C, L), (B, N, C, H, W) -> (B, N, C, H, W)``: ``out[b, n] = tau[b, n](images[b, n])`` per channel, e.g.
    every frame re-exposed to look like the reference. Differentiable in the LUT and the values (piecewise linear);
    8-bit values with ``L = 256`` hit LUT entries exactly.

    Args:
        lut: IMF LUTs ``(B, N, C, L)`` (``C`` may be 1: shared by the channels), levels ``z_i = i / (L - 1)``.
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``).

    Returns:
        mapped stack, shape and dtype of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad shapes, dtypes or values.
        DeviceError: ``lut`` on another device.

    Example:
        >>> x = torch.rand(1, 2, 3, 4, 4)
        >>> ident = torch.linspace(0, 1, 256).expand(1, 2, 3, 256)
        >>> torch.allclose(apply_imf(ident, x), x, atol=1e-6)
        True
    """
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    check_tensor(lut, "lut")
    b, n, c, h, w = images.shape
    if lut.dim() != 4 or lut.shape[0] != b or lut.shape[1] != n or lut.shape[2] not in (1, c) or lut.shape[3] < 2:
        raise ShapeError(
            f"lut: expected (B, N, C, L) = ({b}, {n}, {c} or 1, L >= 2) to match images {tuple(images.shape)}, "
            f"got {tuple(lut.shape)}"
        )
    check_same_device("images", images, "lut", lut)
    out = apply_response(lut.reshape(b * n, lut.shape[2], lut.shape[3]), images.reshape(b * n, c, h, w))
    return out.reshape(b, n, c, h, w)


def _check_args(reference: object, levels: object) -> None:
    if reference is not None:
        check_int(reference, "reference")
    check_int(levels, "levels", minimum=2)


@register_op(
    "imf.histogram",
    inputs=("images",),
    outputs=("imf",),
    function=imf_histogram,
    optional_inputs=("mask",),
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class IMFHistogram(HDROp):
    """Intensity mapping functions to the reference frame by histogram specification (Grossberg & Nayar 2003).

    ``(B, N, C, H, W) -> (B, N, C, L)``; see :func:`imf_histogram` for the arguments.

    Example:
        >>> op = IMFHistogram(reference=0, levels=256)
        >>> op(torch.rand(2, 3, 3, 8, 8)).shape
        torch.Size([2, 3, 3, 256])
    """

    def __init__(self, *, reference: int | None = None, levels: int = 256) -> None:
        super().__init__()
        if isinstance(reference, bool) or not (reference is None or isinstance(reference, int)):
            raise ConfigError(f"reference: expected an int frame index or None, got {reference!r}")
        _check_args(reference, levels)
        self._store_config(reference=reference, levels=levels)

    def forward(self, images: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return imf_histogram(images, mask, **self.get_config())
