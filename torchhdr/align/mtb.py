"""Median threshold bitmap (MTB) alignment of exposure stacks (Ward 2003), batched over stacks and frames.

Ward's observation: thresholding each frame at its own median gives bitmaps that look alike across exposures (the
response is monotone, so the same scene points lie above the median in every frame). The translation between two
frames is the one that minimises the XOR count of their bitmaps, ignoring the pixels within ``exclude_range`` of
the median (noise), searched coarse to fine over an image pyramid with the best of the 9 one-pixel moves per level.

Implementation: 8-bit grey levels; exact medians from ``bincount`` histograms (any image size); bitmaps packed
64 pixels per ``int64`` word along rows, so a candidate shift costs word shifts, XOR/AND and a SWAR popcount on
``H * W / 64`` words. All pairs (every non-reference frame of every stack) and all candidate shifts are searched
at once; the only Python loops run over pyramid levels and candidate suppression.

Two methods:

* ``"opencv"`` reproduces ``cv2.AlignMTB().process`` / ``calculateShift`` exactly: the grey image OpenCV computes
  from the BGR frame (``COLOR_RGB2GRAY`` on BGR data: weights 0.299 / 0.587 / 0.114 on B / G / R, 15-bit fixed
  point), nearest-neighbour pyramid of ``min(max_bits - 1, floor(log2(max(H, W))) - 1)`` levels, OpenCV's median
  (one level above the half-count level), raw XOR counts and its tie order (first strict minimum, dx outer).
* ``"robust"`` (default): BT.601 grey of the RGB frame; 2x2 mean pyramid whose top level keeps at least
  ``min_size`` pixels on its short side; an exhaustive search of ``+-max_shift`` pixels at the top level scored by
  the XOR fraction (XOR count / compared pixels, so large shifts are not favoured by their smaller overlap); the
  ``candidates`` best well-separated top-level shifts refined level by level (the better half kept after each
  level below the top, one from 128 px on the short side), the winner being the candidate with
  the lowest XOR fraction at full resolution. When ``max_shift`` exceeds 2% of the short side (small frames,
  large shifts), every hypothesis thresholds both frames at the medians of their OVERLAP only (the frames see
  different parts of the scene, which moves a global median noticeably), and a final one-pixel polish recomputes
  them at the chosen shift. Ties of the XOR fraction go to the current shift, and a small weight (0.1) on the XOR
  fraction without the exclusion band separates shifts the band makes indistinguishable. Levels above 2^20
  pixels are scored on a uniform sample of rows (still exact to the pixel). With ``pairs="neighbour"`` (default)
  each frame is matched with its neighbour towards the reference (1-2 stops apart instead of up to 4) and the
  shifts are summed along the chain, each frame's total searched within ``max_shift`` of zero. Measured with
  ``tests/align/measure_targets.py``: exact shifts for >= 99% of frames at 512x384 and >= 95% at 160x120 under
  +-32 px shake (OpenCV's algorithm: about 30% at 160x120).

Speed (CPU): the input value check (finite, in [0, 1], tested on the bit patterns) and the grey conversion share
one read of the float stack (blocks of about 512 KB, :func:`_checked_grey`). Bitmaps are made with uint8
arithmetic on scalar levels (``g > m`` is ``clamp(g, m, m + 1) - m``; outside the band is the same test on the
wrapping difference ``(g - lo) mod 256 > hi - lo``), several times faster than uint8 comparisons. Levels scored on a
sample of rows build bitmaps for the compared rows only (:func:`_sampled_counts`: the reference's sampled rows and
the moving frame's rows they meet under each candidate), so the full-resolution frames are never thresholded,
packed or shifted as a whole; their medians still come from the full histograms.

uint8 input: frames may also be given as their 8-bit codes ``z = 255 x`` (``(B, N, C, H, W)`` uint8, as read from
8-bit files; the bytes ``cv2.AlignMTB`` is given). There is then no float stack to read and no value check (every
code is valid); the grey levels come from int16 fixed-point arithmetic in cache-sized blocks (:func:`_grey_codes`),
exactly OpenCV's ``cvtColor`` (``"opencv"``: the same grey as the float frames ``z / 255``).
"""

from __future__ import annotations

import math
import sys

import torch

from ..core.checks import (
    _INT_VIEW,
    check_choice,
    check_float,
    check_frames,
    check_int,
    check_ndim,
    check_positive,
    check_stack,
    float_bits,
    value_checks_enabled,
)
from ..core.errors import ConfigError
from ..core.registry import HDROp, register_op

__all__ = ["MTB_METHODS", "MTB_PAIRS", "AlignMTB", "align_mtb", "mtb_bitmaps", "mtb_grey", "mtb_shift"]

#: search methods of :func:`align_mtb`
MTB_METHODS = ("robust", "opencv")
#: which frame each frame is matched with: its neighbour towards the reference (shifts chained) or the reference
MTB_PAIRS = ("neighbour", "reference")
#: robust search: thresholds over the overlap when max_shift exceeds this fraction of the short side
_OVERLAP_RATIO = 0.02

#: a candidate set is pruned to its best member once a level's short side reaches this many pixels
_PRUNE_SIDE = 128
#: below the top level, hypotheses beyond this many are halved per level (the better half by score)
_HALVE_ABOVE = 2

_M1 = 0x5555555555555555
_M2 = 0x3333333333333333
_M4 = 0x0F0F0F0F0F0F0F0F
_H01 = 0x0101010101010101
_CONSTS: dict[tuple[int, str], torch.Tensor] = {}


def _word(value: int, like: torch.Tensor) -> torch.Tensor:
    """``value`` as a 0-dim int64 tensor on ``like``'s device: ``x & tensor`` runs the vectorised kernel where ``x &
    <large Python int>`` takes a scalar path about 4x slower on CPU (measured with torch 2.13)."""
    key = (value, str(like.device))
    c = _CONSTS.get(key)
    if c is None:
        with torch.inference_mode(False):  # a normal tensor: usable inside and outside inference mode
            c = _CONSTS[key] = torch.tensor(value, dtype=torch.int64, device=like.device)
    return c


# --------------------------------------------------------------------------------------------------------------
# grey levels, pyramid, medians, bitmaps


def mtb_grey(images: torch.Tensor, *, method: str = "robust") -> torch.Tensor:
    """8-bit grey levels of every frame, as MTB alignment sees them.

    ``(B, N, C, H, W) -> (B, N, H, W)`` uint8. ``"robust"``: BT.601 luma of RGB, ``round(255 (0.299 R + 0.587 G +
    0.114 B))`` (half up). ``"opencv"``: exactly the grey image that ``cv2.AlignMTB.process`` computes from the
    8-bit BGR frame: each channel quantised to 8 bits (``round(255 x)``, half up), then ``cvtColor`` with
    ``COLOR_RGB2GRAY`` on BGR data, so the weights fall on B, G, R (0.299 B + 0.587 G + 0.114 R) in 15-bit fixed
    point. One channel is quantised as is; other channel counts are averaged after quantisation.

    uint8 frames are taken as the codes ``z = 255 x`` (as read from 8-bit files): no value pass and no float
    copy. ``"opencv"`` gives exactly the grey of the float frames ``z / 255``; ``"robust"`` uses the same 15-bit
    fixed-point weights in RGB order, ``(9798 R + 19235 G + 3735 B + 16384) >> 15`` (``cvtColor`` RGB2GRAY), which
    differs from the float luma by one level for 0.12% of the 2^24 RGB triplets (the alignment sees the same
    bitmaps up to those pixels).

    Args:
        images: exposure stack ``(B, N, C, H, W)``, float in [0, 1] or uint8 codes (``255 x``; no value pass).
        method: ``"robust"`` or ``"opencv"`` (see above).

    Returns:
        grey levels ``(B, N, H, W)`` uint8.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack. ConfigError: bad ``method``.

    Example:
        >>> x = torch.tensor([1.0, 0.0, 0.0]).reshape(1, 1, 3, 1, 1)
        >>> mtb_grey(x).item(), mtb_grey(x, method="opencv").item()
        (76, 29)
    """
    check_choice(method, "method", MTB_METHODS)
    return _checked_grey(images, method)


#: CPU: the input value check and the grey conversion run together on blocks of about this many bytes (cache)
_CHUNK_BYTES = 1 << 19


def _checked_pass(images: torch.Tensor, visit) -> bool:
    """The input value check of :func:`~torchhdr.core.checks.check_stack` (finite, in [0, 1]) in one read of a
    contiguous CPU stack, in blocks of whole rows of about ``_CHUNK_BYTES``, calling ``visit(m, y0, y1, block)``
    with each block ``(C, y1 - y0, W)`` of frame ``m`` (of ``B N``) while it is in cache. Returns False, having
    run nothing, where the fast path does not apply (not CPU, not contiguous, small, checks disabled): the caller
    then runs ``check_stack`` and its own full computation. On bad values ``check_stack`` raises its detailed
    error after the pass. The min / max are taken per contiguous channel run (NaN propagates)."""
    check_float(images, "images")
    check_ndim(images, 5, "images", "(B, N, C, H, W)")
    b, n, c, h, w = images.shape
    row_bytes = b * n * c * w * images.element_size()
    if (images.device.type != "cpu" or not value_checks_enabled() or not images.is_contiguous()
            or n < 1 or row_bytes * h < 8 * _CHUNK_BYTES):
        return False
    frames = images.reshape(b * n, c, h * w)  # each channel plane of each frame is contiguous
    bits = frames.view(_INT_VIEW[images.dtype]) if images.dtype in _INT_VIEW else None
    rows = max(1, (_CHUNK_BYTES // (c * images.element_size())) // w)
    lows, highs = [], []
    for m in range(b * n):
        for y in range(0, h, rows):
            y1 = min(h, y + rows)
            block = frames[m, :, y * w : y1 * w]  # (C, L): C contiguous runs
            scan = block if bits is None else bits[m, :, y * w : y1 * w]
            for ch in range(c):  # contiguous scans: aminmax of a strided block is several times slower
                lo, hi = torch.aminmax(scan[ch])
                lows.append(lo)
                highs.append(hi)
            visit(m, y, y1, block.view(c, y1 - y, w))
    lo, hi = torch.stack(lows).min().item(), torch.stack(highs).max().item()  # NaN propagates (floats)
    if bits is not None:  # bit patterns: [0, bits(1.0)] is exactly the finite values in [0, 1] (-0.0 aside)
        ok = lo >= 0 and hi <= float_bits(1.0, images.dtype)
    else:
        ok = math.isfinite(lo) and math.isfinite(hi) and lo >= 0.0 and hi <= 1.0
    if not ok:
        check_stack(images)  # raises the detailed ValueRangeError (or passes: -0.0)
    return True


def _checked_grey(images: torch.Tensor, method: str) -> torch.Tensor:
    """:func:`~torchhdr.core.checks.check_stack` and :func:`_grey` in one pass over the input.

    On CPU, a contiguous stack is read in blocks of rows (:func:`_checked_pass`): each block's ``aminmax`` (the
    value check) and its grey conversion run while the block is in cache, so the float input is read from memory
    once instead of twice. Elsewhere: ``check_stack`` then :func:`_grey`.
    """
    if not images.is_floating_point():  # uint8 codes: every value is valid (other dtypes raise)
        return _grey(check_frames(images), method)
    check_float(images, "images")
    check_ndim(images, 5, "images", "(B, N, C, H, W)")
    b, n, _, h, w = images.shape
    out = torch.empty(b * n, h, w, dtype=torch.uint8)

    def grey(m: int, y0: int, y1: int, block: torch.Tensor) -> None:
        out[m, y0:y1] = _grey(block.unsqueeze(0).unsqueeze(0), method)[0, 0]

    if not _checked_pass(images, grey):
        check_stack(images)
        return _grey(images, method)
    return out.reshape(b, n, h, w)


def _grey(images: torch.Tensor, method: str) -> torch.Tensor:
    """``(B, N, C, H, W)`` -> ``(B, N, H, W)`` uint8 grey levels (exact integer arithmetic carried in float: every
    intermediate is an integer below 2^24; uint8 codes: :func:`_grey_codes`)."""
    if images.dtype == torch.uint8:
        return _grey_codes(images, method)
    c = images.shape[2]
    work = torch.float64 if images.dtype == torch.float64 else torch.float32
    if method == "robust" and c == 3:  # one rounding of the float luma (4 passes instead of 12)
        half = torch.tensor(0.5, dtype=work, device=images.device)
        g = torch.add(half, images[:, :, 0].to(work), alpha=255.0 * 0.299)
        g.add_(images[:, :, 1].to(work), alpha=255.0 * 0.587).add_(images[:, :, 2].to(work), alpha=255.0 * 0.114)
        return g.clamp_(0.0, 255.0).to(torch.uint8)

    def q(ch: int) -> torch.Tensor:  # round(255 x), half up
        return torch.mul(images[:, :, ch], 255.0).to(work).add_(0.5).floor_()

    if c == 1:
        return q(0).to(torch.uint8)
    if c == 3:
        wr, wg, wb = (9798.0, 19235.0, 3735.0) if method == "robust" else (3735.0, 19235.0, 9798.0)
        g = q(0).mul_(wr)
        g.add_(q(1), alpha=wg).add_(q(2), alpha=wb).add_(16384.0)
        return g.mul_(1.0 / 32768.0).floor_().to(torch.uint8)
    total = q(0)
    for ch in range(1, c):
        total += q(ch)
    return total.add_(c // 2).div_(c).floor_().to(torch.uint8)


#: BT.601 luma weights in OpenCV's 15-bit fixed point (cvtColor RGB2GRAY: R, G, B)
_LUMA_FIXED = (9798, 19235, 3735)
#: CPU: uint8 grey conversion in blocks of about this many pixels (int16 temporaries stay in cache)
_CODE_BLOCK = 1 << 17


def _fixed_luma(r: torch.Tensor, g: torch.Tensor, b: torch.Tensor, weights: tuple[int, int, int],
                out: torch.Tensor, tmp: list[torch.Tensor]) -> None:
    """``out = (w0 r + w1 g + w2 b + 16384) >> 15`` exactly, for uint8 ``r, g, b`` and 15-bit weights summing
    to 32768, with int16 temporaries ``tmp`` (5 tensors of ``r``'s shape; int16 arithmetic is several times
    faster than int32 here and needs no widening copies).

    Each weight is split as ``256 h + l``: ``S = 256 H + L`` with ``H = sum h_k c_k + 64`` (at most 32449) and
    ``L = sum l_k c_k``; ``floor(S / 2^15) = floor((H + floor(L / 256)) / 128)``. ``L`` itself can exceed int16,
    so the one low weight of at least 128 (there is at most one, the weights sum to 128 * 256) contributes its
    ``128 c`` after a first halving: ``floor(L / 256) = floor((floor(L' / 128) + c) / 2)``, ``L' <= 32640``.
    Verified for all 2^24 triplets in the tests."""
    cr, cg, cb, hi, lo = tmp
    cr.copy_(r)
    cg.copy_(g)
    cb.copy_(b)
    chans = (cr, cg, cb)
    torch.mul(cr, weights[0] >> 8, out=hi)
    hi.add_(cg, alpha=weights[1] >> 8).add_(cb, alpha=weights[2] >> 8).add_(64)
    low = [wt & 255 for wt in weights]
    big = [k for k in range(3) if low[k] >= 128]
    for k in big:
        low[k] -= 128
    torch.mul(cr, low[0], out=lo)
    lo.add_(cg, alpha=low[1]).add_(cb, alpha=low[2]).bitwise_right_shift_(7)
    for k in big:
        lo.add_(chans[k])
    lo.bitwise_right_shift_(1)
    hi.add_(lo).bitwise_right_shift_(7)
    out.copy_(hi)


def _grey_codes(images: torch.Tensor, method: str, out: torch.Tensor | None = None) -> torch.Tensor:
    """``(B, N, C, H, W)`` uint8 codes -> ``(B, N, H, W)`` uint8 grey levels.

    Three channels: BT.601 luma in OpenCV's 15-bit fixed point, ``(9798 R + 19235 G + 3735 B + 16384) >> 15``
    (``"robust"``, RGB order) or with the weights on B, G, R (``"opencv"``: exactly ``cvtColor(COLOR_RGB2GRAY)``
    of BGR data, as :func:`mtb_grey` computes from float frames). One channel: the codes. Other counts: the
    rounded mean of the codes. ``out``: an optional ``(B, N, H, W)`` uint8 tensor (may be a view) to write."""
    b, n, c, h = images.shape[:4]
    rest = tuple(images.shape[4:])  # (W,), or any trailing layout of a strided view (row / column bands)
    w = math.prod(rest)
    if out is None:
        out = torch.empty(b, n, h, *rest, dtype=torch.uint8, device=images.device)
    if c == 1:
        out.copy_(images[:, :, 0])
        return out
    if c != 3:
        total = images[:, :, 0].to(torch.int32)
        for ch in range(1, c):
            total += images[:, :, ch]
        out.copy_(total.add_(c // 2).div_(c, rounding_mode="floor"))
        return out
    weights = _LUMA_FIXED if method == "robust" else _LUMA_FIXED[::-1]
    if images.device.type != "cpu" or h * w <= _CODE_BLOCK:  # whole frames at once
        tmp = [torch.empty(b, n, h, *rest, dtype=torch.int16, device=images.device) for _ in range(5)]
        _fixed_luma(images[:, :, 0], images[:, :, 1], images[:, :, 2], weights, out, tmp)
        return out
    rows = max(1, _CODE_BLOCK // max(w, 1))
    tmp = [torch.empty(rows, *rest, dtype=torch.int16) for _ in range(5)]
    for i in range(b):
        for j in range(n):
            f = images[i, j]
            for y in range(0, h, rows):
                y1 = min(h, y + rows)
                _fixed_luma(f[0, y:y1], f[1, y:y1], f[2, y:y1], weights, out[i, j, y:y1],
                            [t[: y1 - y] for t in tmp])
    return out


def _downsample(g: torch.Tensor, method: str) -> torch.Tensor:
    """One pyramid level down: ``(M, H, W) -> (M, H // 2, W // 2)`` uint8."""
    h, w = g.shape[-2:]
    h2, w2 = h // 2, w // 2
    if method == "opencv":  # cv2.resize(INTER_NEAREST): source index floor(i * src / dst)
        if h2 == 0 or w2 == 0:
            return g[..., :h2, :w2]
        iy = torch.arange(h2, device=g.device).mul_(h).div_(h2, rounding_mode="floor")
        ix = torch.arange(w2, device=g.device).mul_(w).div_(w2, rounding_mode="floor")
        return g.index_select(-2, iy).index_select(-1, ix)
    x = g[..., : 2 * h2, : 2 * w2]
    acc = x[..., 0::2, 0::2].to(torch.int16)  # 2x2 mean, rounded half up (strided adds: no reduction kernel)
    acc += x[..., 1::2, 0::2]
    acc += x[..., 0::2, 1::2]
    acc += x[..., 1::2, 1::2]
    return acc.add_(2).bitwise_right_shift_(2).to(torch.uint8)


def _histograms(g: torch.Tensor) -> torch.Tensor:
    """256-level histograms of the rows of ``g`` ``(M, ...)`` uint8 -> ``(M, 256)`` int64."""
    m = g.shape[0]
    flat = g.reshape(m, -1)
    if g.device.type == "cpu":  # uint8 bincount per frame: no int64 index copy of the frame
        return torch.stack([torch.bincount(flat[i], minlength=256) for i in range(m)]) if m else \
            torch.zeros(0, 256, dtype=torch.int64)
    offs = torch.arange(m, device=g.device).mul_(256).unsqueeze(1)
    return torch.bincount((flat.to(torch.int64) + offs).reshape(-1), minlength=256 * m).reshape(m, 256)


def _median_of(hist: torch.Tensor, method: str, total: int) -> torch.Tensor:
    """Median levels ``(M,)`` of histograms ``(M, 256)`` of ``total`` pixels each."""
    cum = hist.cumsum(dim=1)
    if method == "opencv":  # OpenCV getMedian: one past the level where the count reaches total // 2
        thresh = total // 2
        if thresh == 0:
            return torch.zeros(hist.shape[0], dtype=torch.int64, device=hist.device)
        return (cum < thresh).sum(dim=1).add_(1)
    return (cum < (total + 1) // 2).sum(dim=1)  # the level of the ceil(total / 2)-th value


def _medians(g: torch.Tensor, method: str) -> torch.Tensor:
    """Per-row median level of ``g`` ``(M, H, W)`` uint8 -> ``(M,)`` int64 (exact, histogram based)."""
    return _median_of(_histograms(g), method, g.shape[-1] * g.shape[-2])


def _threshold(g: torch.Tensor, med: torch.Tensor, exclude: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Threshold and exclusion bitmaps of ``g`` ``(M, H, W)`` uint8 at per-row levels ``med`` ``(M,)``."""
    m = med.reshape(-1, 1, 1)
    hi = (m + exclude).clamp(max=255)  # g > 255 never holds: clamping is exact
    lo = (m - exclude).clamp(0, 255)  # 0 <= lo <= hi <= 255
    tb = g > m.clamp(max=255).to(torch.uint8)
    # g outside [lo, hi]  <=>  (g - lo) mod 256 > hi - lo: one uint8 subtraction (wraps) and one comparison
    eb = torch.sub(g, lo.to(torch.uint8)) > (hi - lo).to(torch.uint8)
    if exclude == 0:  # median 256 (OpenCV, mostly saturated frame): |255 - 256| > 0 counts too
        eb |= g.eq(255) & (m > 255)
    return tb, eb


#: CPU: frames of at least this many pixels are thresholded one by one with scalar bounds (see _threshold_words)
_SCALAR_THRESHOLD_PIXELS = 1 << 14


def _above_bytes(x: torch.Tensor, level: int, out: torch.Tensor) -> torch.Tensor:
    """``x > level`` as 0 / 1 bytes into ``out`` (uint8, may be ``x``): ``clamp(x, level, level + 1) - level``, a
    vectorised uint8 kernel with a scalar level (several times faster than a uint8 comparison on CPU)."""
    if level >= 255:
        return out.zero_()
    if level < 0:
        return out.fill_(1)
    return torch.clamp(x, level, level + 1, out=out).sub_(level)


def _below_bytes(x: torch.Tensor, level: int, out: torch.Tensor) -> torch.Tensor:
    """``x < level`` as 0 / 1 bytes into ``out`` (uint8): ``level - clamp(x, level - 1, level)`` (see
    :func:`_above_bytes`)."""
    if level <= 0:
        return out.zero_()
    if level > 255:
        return out.fill_(1)
    return torch.clamp(x, level - 1, level, out=out).neg_().add_(level)  # uint8 wraps: level - clamp


def _threshold_words(g: torch.Tensor, med: torch.Tensor, exclude: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Packed (:func:`_pack`) threshold and exclusion bitmaps of :func:`_threshold`: ``(M, H, W) -> (M, H, K)``.

    On CPU, large frames take the bit as arithmetic on uint8 with the frame's levels as scalars, ``g > m`` being
    ``clamp(g, m, m + 1) - m`` and ``g`` outside ``[lo, hi]`` being ``clamp((g - lo) mod 256, r, r + 1) - r``
    (``r = hi - lo``): vectorised uint8 kernels, several times faster than uint8 comparisons with a broadcast
    level. Same bits as ``_pack(*_threshold(g, med, exclude))``.
    """
    h, w = g.shape[-2:]
    if (g.device.type != "cpu" or h * w < _SCALAR_THRESHOLD_PIXELS
            or (exclude == 0 and bool((med > 255).any()))):
        tb, eb = _threshold(g, med, exclude)
        return _pack(tb), _pack(eb)
    tb, eb = torch.empty_like(g), torch.empty_like(g)
    for i, level in enumerate(med.reshape(-1).tolist()):
        t = min(level, 255)
        lo, hi = max(0, min(level - exclude, 255)), min(level + exclude, 255)
        _above_bytes(g[i], t, tb[i])
        _above_bytes(torch.sub(g[i], lo, out=eb[i]), hi - lo, eb[i])  # (g - lo) mod 256 > hi - lo
    return _pack(tb.view(torch.bool)), _pack(eb.view(torch.bool))


def _bitmaps(g: torch.Tensor, exclude: int, method: str) -> tuple[torch.Tensor, torch.Tensor]:
    return _threshold(g, _medians(g, method), exclude)


def _exclude_levels(exclude_range: float) -> int:
    return math.floor(exclude_range * 255.0 + 0.5)


def mtb_bitmaps(
    images: torch.Tensor, *, exclude_range: float = 4 / 255, method: str = "robust"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Median threshold bitmaps and exclusion bitmaps of every frame (Ward 2003), full resolution.

    ``(B, N, C, H, W) -> (B, N, 1, H, W), (B, N, 1, H, W)`` bool: ``threshold = grey > median`` and
    ``exclusion = |grey - median| > exclude_range`` (True = pixel is compared), with the 8-bit grey of
    :func:`mtb_grey` and the exact per-frame median level (``"robust"``: the level of the ``ceil(HW / 2)``-th
    smallest value; ``"opencv"``: OpenCV's ``getMedian``, one level above the level where the count reaches
    ``HW // 2``, as in ``cv2.AlignMTB.computeBitmaps``).

    Args:
        images: exposure stack ``(B, N, C, H, W)``, float in [0, 1] or uint8 codes (``255 x``; no value pass).
        exclude_range: half-width of the noise band around the median, in [0, 1] units (rounded to 8-bit levels;
            ``4 / 255`` is OpenCV's default 4).
        method: ``"robust"`` or ``"opencv"``.

    Returns:
        ``(threshold, exclusion)`` bitmaps, bool ``(B, N, 1, H, W)``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack. ConfigError: bad ``exclude_range`` / ``method``.

    References:
        G. Ward, "Fast, Robust Image Registration for Compositing High Dynamic Range Photographs from Hand-Held
        Exposures", Journal of Graphics Tools 8(2), 2003; seed 002 (section 3.4.1).

    Example:
        >>> x = torch.linspace(0, 1, 16).reshape(1, 1, 1, 4, 4)
        >>> tb, eb = mtb_bitmaps(x)
        >>> int(tb.sum()), int(eb.sum())
        (8, 15)
    """
    check_choice(method, "method", MTB_METHODS)
    _check_exclude(exclude_range)
    g = _checked_grey(images, method)
    b, n, _, h, w = images.shape
    g = g.reshape(b * n, h, w)
    tb, eb = _bitmaps(g, _exclude_levels(exclude_range), method)
    return tb.reshape(b, n, 1, h, w), eb.reshape(b, n, 1, h, w)


# --------------------------------------------------------------------------------------------------------------
# packed bitmaps


def _pack(bits: torch.Tensor) -> torch.Tensor:
    """Bool ``(M, H, W)`` -> ``(M, H, K)`` int64 words, ``K = ceil(W / 64)``; pixel x is bit ``x % 64`` of word
    ``x // 64`` (bits past W are 0). Eight bool bytes are read as one int64 and gathered into one byte by a
    multiplication (``0x0102040810204080``), so packing costs a few passes over ``H W / 8`` words."""
    m, h, w = bits.shape
    k = (w + 63) // 64
    if w % 8:
        bits = torch.nn.functional.pad(bits.view(torch.uint8), (0, 8 - w % 8)).view(torch.bool)
    eight = bits.contiguous().view(torch.uint8).reshape(m, h, -1, 8).view(torch.int64).squeeze(-1)
    if not _LITTLE:  # pragma: no cover - big-endian hosts only
        eight = eight.flip(-1)
    byte = (eight * _PACK8).bitwise_right_shift_(56).to(torch.uint8)  # (M, H, ceil(W / 8))
    if byte.shape[-1] != k * 8:
        byte = torch.nn.functional.pad(byte, (0, k * 8 - byte.shape[-1]))
    return byte.contiguous().view(torch.int64) if _LITTLE else _bytes_to_words(byte)


_LITTLE = sys.byteorder == "little"
_PACK8 = 0x0102040810204080


def _bytes_to_words(byte: torch.Tensor) -> torch.Tensor:  # pragma: no cover - big-endian hosts only
    b = byte.reshape(*byte.shape[:-1], -1, 8).to(torch.int64)
    out = b[..., 0]
    for i in range(1, 8):
        out = out | (b[..., i] << (8 * i))
    return out


def _popcount_sum(x: torch.Tensor) -> torch.Tensor:
    """Number of set bits of int64 words summed over the last two dims: ``(..., H, K) -> (...)`` int64 (SWAR:
    bit pairs, nibbles, bytes, then one multiply gathers the byte counts)."""
    m1, m2, m4 = _word(_M1, x), _word(_M2, x), _word(_M4, x)
    x = x - ((x >> 1) & m1)
    x = (x & m2) + ((x >> 2) & m2)
    x = (x + (x >> 4)) & m4
    x = (x * _H01) >> 56
    return x.sum(dim=(-2, -1))


def _shift_words(words: torch.Tensor, shifts: torch.Tensor, pad: int = 0) -> torch.Tensor:
    """Translate packed bitmaps, ``out(x, y) = in(x - dx, y - dy)`` with zeros shifted in.

    ``words`` ``(M, H, K)``, ``shifts`` ``(M, Q, 2)`` long (any size, per row and candidate) -> ``(M, Q, H, K)``,
    or with ``pad`` a canvas ``(M, Q, H + 2 pad, K + 2)`` that also holds ``pad`` rows and one word beyond each
    border (so that later small moves bring back the pixels a crop would have lost). Bits past the frame width
    may be set; they are always ANDed with a reference bitmap (zero there).
    """
    m, h, k = words.shape
    q = shifts.shape[1]
    dev = words.device
    pw = 1 if pad else 0
    dx, dy = shifts[..., 0], shifts[..., 1]  # (M, Q)
    src_y = torch.arange(-pad, h + pad, device=dev).reshape(1, 1, -1) - dy.unsqueeze(-1)  # (M, Q, H')
    ok_y = (src_y >= 0) & (src_y < h)
    wq = torch.div(dx, 64, rounding_mode="floor")
    r = (dx - 64 * wq).unsqueeze(-1).unsqueeze(-1)  # (M, Q, 1, 1) in 0..63
    k1 = torch.arange(-pw, k + pw, device=dev).reshape(1, 1, -1) - wq.unsqueeze(-1)  # (M, Q, K')
    k0 = k1 - 1
    flat = words.reshape(m, h * k)
    row = src_y.clamp(0, h - 1).unsqueeze(-1) * k  # (M, Q, H, 1)

    def take(kk: torch.Tensor) -> torch.Tensor:
        ok = ok_y.unsqueeze(-1) & ((kk >= 0) & (kk < k)).unsqueeze(-2)  # (M, Q, H, K)
        idx = (row + kk.clamp(0, k - 1).unsqueeze(-2)).reshape(m, -1)
        v = torch.gather(flat, 1, idx).reshape(m, q, h + 2 * pad, k + 2 * pw)
        return v.masked_fill_(~ok, 0)

    lo = take(k1) << r
    hi = (take(k0) >> (64 - r).clamp(max=63)) & ((torch.ones_like(r) << r) - 1)  # logical shift; 0 when r = 0
    return lo | hi


def _shift_small(words: torch.Tensor, dx: int, dy: int) -> torch.Tensor:
    """``_shift_words`` for one small move ``|dx| < 64`` shared by all rows: slices and word shifts, no gather."""
    out = torch.zeros_like(words)
    h = words.shape[-2]
    if abs(dy) >= h:
        return out
    src = words[..., max(0, -dy) : h - max(0, dy), :]
    dst = out[..., max(0, dy) : h - max(0, -dy), :]
    if dx == 0:
        dst.copy_(src)
    elif dx > 0:
        torch.bitwise_left_shift(src, dx, out=dst)
        dst[..., 1:] |= (src[..., :-1] >> (64 - dx)) & _word((1 << dx) - 1, src)
    else:
        s = -dx
        torch.bitwise_right_shift(src, s, out=dst)
        dst &= _word((1 << (64 - s)) - 1, src)  # logical shift
        dst[..., :-1] |= src[..., 1:] << (64 - s)
    return out


def _errors(
    ref: tuple[torch.Tensor, ...], mov: tuple[torch.Tensor, ...], shifts: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """XOR counts and compared-pixel counts ``(M, Q)`` of packed bitmaps for candidate shifts ``(M, Q, 2)``."""
    rt, re = ref[:2]
    st = _shift_words(mov[0], shifts)
    se = _shift_words(mov[1], shifts)
    both = se & re.unsqueeze(1)
    err = _popcount_sum((st ^ rt.unsqueeze(1)) & both)
    return err, _popcount_sum(both)


def _errors_local(
    ref: tuple[torch.Tensor, ...], mov: tuple[torch.Tensor, ...], base: torch.Tensor, moves: list[tuple[int, int]],
    tiebreak: bool, step: int = 1, valid: bool = True,
) -> tuple[torch.Tensor, ...]:
    """Counts ``(M, P)`` for the shifts ``base + move``: the moving bitmaps are translated by ``base`` ``(M, 2)``
    once (gather, onto a canvas with a margin), then by each small move (row slices and word shifts).

    Returns XOR counts and (``valid``) compared-pixel counts; ``tiebreak`` adds the XOR count of the threshold
    bitmaps without exclusion over the overlap, and the overlap size. ``step > 1`` counts every ``step``-th row of
    the reference only (a uniform sample for large levels; the shifts stay exact to the pixel)."""
    rt, re = ref[0][..., ::step, :], ref[1][..., ::step, :]
    pad = max(1, max(max(abs(a), abs(b)) for a, b in moves))
    h, k = ref[0].shape[-2:]
    mt = _shift_words(mov[0], base.unsqueeze(1), pad).squeeze(1)  # canvas (M, H + 2 pad, K + 2)
    me = _shift_words(mov[1], base.unsqueeze(1), pad).squeeze(1)
    inside = _shift_words(mov[2], base.unsqueeze(1), pad).squeeze(1) if tiebreak else None
    r_in = ref[2][..., ::step, :] if tiebreak else None

    def moved(x: torch.Tensor, dx: int, dy: int) -> torch.Tensor:  # out(x, y) = canvas(x - dx, y - dy)
        rows = x[..., pad - dy : pad - dy + h : step, :]
        return _shift_small(rows, dx, 0)[..., 1 : 1 + k]

    errs, valids, errs_all, overl = [], [], [], []
    for dx, dy in moves:
        st, se = moved(mt, dx, dy), moved(me, dx, dy)
        diff = st ^ rt
        se &= re
        if valid:
            valids.append(_popcount_sum(se))
        errs.append(_popcount_sum(diff & se))
        if tiebreak:
            si = moved(inside, dx, dy) & r_in
            errs_all.append(_popcount_sum(diff & si))
            overl.append(_popcount_sum(si))
    out = (torch.stack(errs, 1), torch.stack(valids, 1) if valid else None)
    if tiebreak:
        out = out + (torch.stack(errs_all, 1), torch.stack(overl, 1))
    return out


def _row_step(pixels: int) -> int:
    """Row stride of the robust counts: levels above ``_SAMPLE_PIXELS`` count a uniform sample of rows."""
    return max(1, pixels // _SAMPLE_PIXELS)


# --------------------------------------------------------------------------------------------------------------
# search

_NINE_OPENCV = [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)]  # OpenCV's loop order: dx outer, dy inner
_NINE_CENTRE = [(0, 0)] + [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)]
_LOCAL_TOP = sorted(((i, j) for i in range(-2, 3) for j in range(-2, 3)), key=lambda d: max(abs(d[0]), abs(d[1])))
#: weight of the no-exclusion XOR fraction in the robust score (breaks ties of the excluded XOR fraction)
_TIEBREAK = 0.1
#: robust search: final one-pixel polishing rounds with thresholds recomputed at the current shift
_POLISH = 3
#: robust search: pixels counted per level at most (every k-th row above it)
_SAMPLE_PIXELS = 1 << 20


def _min_valid(pixels: int) -> int:
    """Fewest compared pixels for a robust score: 1/256 of the level (dark frames keep few pixels outside the
    exclusion band), at least 8."""
    return max(8, pixels // 256)


def _fraction(err: torch.Tensor, valid: torch.Tensor, min_valid: int) -> torch.Tensor:
    frac = err.to(torch.float64) / valid.clamp_min(1).to(torch.float64)
    return torch.where(valid >= min_valid, frac, torch.full_like(frac, float("inf")))


def _pyramid(g: torch.Tensor, top: int, method: str) -> list[torch.Tensor]:
    pyr = [g]
    for _ in range(top):
        pyr.append(_downsample(pyr[-1], method))
    return pyr


def _inside(m: int, h: int, w: int, device: torch.device) -> torch.Tensor:
    """Packed all-ones frames ``(M, H, K)`` (an expanded view): the pixels inside the frame."""
    row = _pack(torch.ones(1, 1, w, dtype=torch.bool, device=device))
    return row.expand(m, h, row.shape[-1])


def _packed_frames(g: torch.Tensor, exclude: int, method: str) -> tuple[torch.Tensor, ...]:
    """Packed (threshold, exclusion, inside) bitmaps of the frames ``g`` ``(M, H, W)``."""
    tb, eb = _threshold_words(g, _medians(g, method), exclude)
    return tb, eb, _inside(*g.shape, g.device)


def _select(words: tuple[torch.Tensor, ...], idx: torch.Tensor) -> tuple[torch.Tensor, ...]:
    return tuple(w.index_select(0, idx) for w in words)


def _search_opencv(pyr: list[torch.Tensor], i_ref: torch.Tensor, i_mov: torch.Tensor, exclude: int):
    """cv2.AlignMTB.calculateShift for the pairs ``(i_ref[m], i_mov[m])`` of the frames of ``pyr``."""
    m = i_ref.shape[0]
    dev = i_ref.device
    shift = torch.zeros(m, 2, dtype=torch.long, device=dev)
    rows = torch.arange(m, device=dev)
    nine = torch.tensor(_NINE_OPENCV, dtype=torch.long, device=dev)
    for level in range(len(pyr) - 1, -1, -1):
        words = _packed_frames(pyr[level], exclude, "opencv")
        total = pyr[level].shape[-1] * pyr[level].shape[-2]
        shift = shift * 2
        ref, mov = _select(words, i_ref), _select(words, i_mov)
        err = _errors_local(ref, mov, shift, _NINE_OPENCV, False, valid=False)[0]
        best = err.argmin(dim=1)  # first minimum in OpenCV's loop order
        keep = err[rows, best] >= total  # OpenCV starts from min_err = total: no candidate below it keeps the shift
        shift = torch.where(keep[:, None], shift, shift + nine[best])
    err, valid = _errors_local(ref, mov, shift, [(0, 0)], False)  # quality at the result (level 0)
    return shift, _fraction(err[:, 0], valid[:, 0], 1)


def _suppressed_topk(frac: torch.Tensor, offsets: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` best offsets ``(M, k, 2)`` of ``offsets`` ``(M, Q, 2)`` by ``frac`` ``(M, Q)``, each at Chebyshev
    distance >= 2 from the better ones (non-maximum suppression); missing ones repeat the best."""
    m = frac.shape[0]
    f = frac.clone()
    picks, scores = [], []
    rows = torch.arange(m, device=frac.device)
    for _ in range(k):
        i = f.argmin(dim=1)
        picks.append(offsets[rows, i])
        scores.append(f[rows, i])
        near = (offsets - offsets[rows, i].unsqueeze(1)).abs().amax(dim=-1) <= 1  # (M, Q)
        f = f.masked_fill(near, float("inf"))
    cand = torch.stack(picks, dim=1)
    score = torch.stack(scores, dim=1)
    bad = ~torch.isfinite(score)
    return torch.where(bad[..., None], cand[:, :1], cand), torch.where(bad, score[:, :1], score)


def _overlap_medians(g: torch.Tensor, shifts: torch.Tensor, moving: bool) -> torch.Tensor:
    """Median level of ``g`` ``(M, H, W)`` over the part that overlaps the other frame under ``shifts``
    ``(M, 2)`` (``out(x) = mov(x - s)``): ``(M,)`` int64. Levels above 2^18 pixels are subsampled with a stride
    (the robust search needs consistent thresholds, not exact ones)."""
    m, h, w = g.shape
    step = max(1, math.ceil(math.sqrt(h * w / float(1 << 18))))
    gs = g[:, ::step, ::step]
    ys = torch.arange(0, h, step, device=g.device)
    xs = torch.arange(0, w, step, device=g.device)
    sgn = 1 if moving else -1  # mov pixel x' meets ref pixel x' + s; ref pixel x meets mov pixel x - s
    px = xs + sgn * shifts[:, 0:1]
    py = ys + sgn * shifts[:, 1:2]
    ok = ((py >= 0) & (py < h)).unsqueeze(-1) & ((px >= 0) & (px < w)).unsqueeze(-2)  # (M, h', w')
    offs = torch.arange(m, device=g.device).mul_(257).reshape(m, 1, 1)
    idx = torch.where(ok, gs.to(torch.int64), torch.full_like(gs, 256, dtype=torch.int64)) + offs
    hist = torch.bincount(idx.reshape(-1), minlength=257 * m).reshape(m, 257)[:, :256]
    total = hist.sum(dim=1, keepdim=True)
    return (hist.cumsum(dim=1) < (total + 1) // 2).sum(dim=1)


def _overlap_words(g_ref, g_mov, base: torch.Tensor, exclude: int):
    """Packed bitmaps of every hypothesis (rows of ``g_ref`` / ``g_mov`` ``(M, H, W)``, shifts ``base``
    ``(M, 2)``), each frame thresholded at its median over the overlap."""
    out = []
    for g, moving in ((g_ref, False), (g_mov, True)):
        tb, eb = _threshold_words(g, _overlap_medians(g, base, moving), exclude)
        out.append((tb, eb, _inside(*g.shape, g.device)))
    return out[0], out[1]


def _robust_score(counts: tuple[torch.Tensor, ...], min_valid: int) -> torch.Tensor:
    err, valid, err_all, overlap = counts
    return _fraction(err, valid, min_valid) + _TIEBREAK * _fraction(err_all, overlap, 1)


def _unique_words(g: torch.Tensor, exclude: int, i_a: torch.Tensor, i_b: torch.Tensor):
    """Packed bitmaps of the frames ``g[i_a]`` and ``g[i_b]``, each distinct frame computed once."""
    uniq, inv = torch.unique(torch.cat([i_a, i_b]), return_inverse=True)
    # every frame used (sorted unique indices 0..M-1): no copy of the level
    words = _packed_frames(g if uniq.shape[0] == g.shape[0] else g.index_select(0, uniq), exclude, "robust")
    return _select(words, inv[: i_a.shape[0]]), _select(words, inv[i_a.shape[0] :])


def _sampled_counts(g: torch.Tensor, i_ref: torch.Tensor, i_mov: torch.Tensor, base: torch.Tensor,
                    moves: list[tuple[int, int]], exclude: int, step: int) -> tuple[torch.Tensor, ...]:
    """The counts of ``_errors_local(ref, mov, base, moves, True, step)`` for the frames ``g[i_ref]`` /
    ``g[i_mov]`` of a level ``(F, H, W)`` uint8, with bitmaps made only for the rows that are compared.

    The reference is compared on every ``step``-th row; for a move ``(dx, dy)`` those rows meet the moving frame's
    rows ``y - base_y - dy``. Those few rows are gathered from the grey level, thresholded at their frame's (full)
    median and packed, and only the horizontal part of the shift is applied to the packed words, so a level of
    ``H W`` pixels costs ``O(H W / step)`` (plus its histograms) instead of thresholding, packing and shifting the
    whole frames. Worth it when ``step`` exceeds the number of distinct ``dy`` (rows are not shared).
    """
    h, w = g.shape[-2:]
    m = i_ref.shape[0]
    dev = g.device
    uniq = torch.unique(torch.cat([i_ref, i_mov]))
    med = torch.empty(g.shape[0], dtype=torch.int64, device=dev)
    med[uniq] = _medians(g if uniq.shape[0] == g.shape[0] else g.index_select(0, uniq), "robust")
    flat = g.reshape(-1, w)  # (F H, W): whole rows are gathered (row copies, not per-pixel indexing)
    ys = torch.arange(0, h, step, device=dev)
    ns = ys.shape[0]
    # reference rows: each distinct reference frame once
    u_ref, inv_ref = torch.unique(i_ref, return_inverse=True)
    r = flat.index_select(0, (u_ref.unsqueeze(1) * h + ys).reshape(-1)).reshape(-1, ns, w)
    rt, re = (x.index_select(0, inv_ref) for x in _threshold_words(r, med[u_ref], exclude))  # (M, ns, K)
    # moving rows met by the compared rows, for every distinct dy at once: (M, D, ns)
    dys = sorted({d for _, d in moves})
    src = ys.reshape(1, 1, -1) - base[:, 1].reshape(-1, 1, 1) - torch.tensor(dys, device=dev).reshape(1, -1, 1)
    ok = ((src >= 0) & (src < h)).unsqueeze(-1)  # (M, D, ns, 1)
    r = flat.index_select(0, (i_mov.reshape(-1, 1, 1) * h + src.clamp(0, h - 1)).reshape(-1))
    k = rt.shape[-1]
    mt, me = (x.reshape(m, len(dys), ns, k) * ok  # 0 words on rows outside the frame
              for x in _threshold_words(r.reshape(m, -1, w), med[i_mov], exclude))
    row = _pack(torch.ones(1, 1, w, dtype=torch.bool, device=dev))  # (1, 1, K): the pixels inside a row
    inside = row.expand(m, ns, k).unsqueeze(1) * ok
    out: dict[tuple[int, int], tuple[torch.Tensor, ...]] = {}
    for j, dy in enumerate(dys):
        dxs = [dx for dx, d in moves if d == dy]
        sx = base[:, :1].unsqueeze(1) + torch.tensor(dxs, dtype=base.dtype, device=dev).reshape(1, -1, 1)
        shifts = torch.cat([sx, torch.zeros_like(sx)], dim=-1)  # (M, Q, 2): horizontal only
        st, se, si = (_shift_words(x[:, j], shifts) for x in (mt, me, inside))  # (M, Q, ns, K)
        diff = st ^ rt.unsqueeze(1)
        se &= re.unsqueeze(1)
        si &= row
        counts = (_popcount_sum(diff & se), _popcount_sum(se), _popcount_sum(diff & si), _popcount_sum(si))
        for q, dx in enumerate(dxs):
            out[(dx, dy)] = tuple(c[:, q] for c in counts)
    return tuple(torch.stack([out[mv][i] for mv in moves], dim=1) for i in range(4))


def _search_robust(pyr: list[torch.Tensor], i_ref, i_mov, centre: torch.Tensor, exclude: int, max_shift: int,
                   candidates: int, overlap_medians: bool):
    """Robust search for the pairs ``(i_ref[m], i_mov[m])``: shifts within ``max_shift`` of ``centre`` (M, 2)."""
    top = len(pyr) - 1
    m = i_ref.shape[0]
    dev = i_ref.device
    rows = torch.arange(m, device=dev)
    # 1. exhaustive search at the top level (global medians): the best well-separated hypotheses
    radius = -(-max_shift // (1 << top)) + 1
    r = torch.arange(-radius, radius + 1, device=dev)
    grid = torch.stack(torch.meshgrid(r, r, indexing="xy"), dim=-1).reshape(-1, 2)  # (Q, 2) (dx, dy)
    grid = grid[grid.abs().amax(dim=1).argsort(stable=True)]  # nearest offsets first: ties prefer small shifts
    grid = torch.div(centre, 1 << top, rounding_mode="floor").unsqueeze(1) + grid  # (M, Q, 2)
    lh, lw = pyr[top].shape[-2:]
    if overlap_medians:  # every candidate shift with its own overlap thresholds
        q = grid.shape[1]
        g = pyr[top]
        flat = grid.reshape(m * q, 2)
        ref, mov = _overlap_words(g.index_select(0, i_ref.repeat_interleave(q)),
                                  g.index_select(0, i_mov.repeat_interleave(q)), flat, exclude)
        err, valid = _errors(ref, mov, flat.unsqueeze(1))
        err, valid = err.reshape(m, q), valid.reshape(m, q)
    else:
        ref, mov = _unique_words(pyr[top], exclude, i_ref, i_mov)
        err, valid = _errors(ref, mov, grid)
    cand, score = _suppressed_topk(_fraction(err, valid, _min_valid(lh * lw)), grid, candidates)  # (M, K, 2)
    # 2. each hypothesis refined down the pyramid (thresholds over its overlap where the shifts are large)
    for level in range(top, -1, -1):
        g = pyr[level]
        lh, lw = g.shape[-2:]
        kk = cand.shape[1]
        base = (cand if level == top else cand * 2).reshape(m * kk, 2)
        moves = _NINE_CENTRE if level < top else _LOCAL_TOP
        hyp_ref = i_ref.repeat_interleave(kk)
        hyp_mov = i_mov.repeat_interleave(kk)
        step = _row_step(lh * lw)
        if overlap_medians:
            ref, mov = _overlap_words(g.index_select(0, hyp_ref), g.index_select(0, hyp_mov), base, exclude)
            counts = _errors_local(ref, mov, base, moves, True, step)
        elif step > len({d for _, d in moves}):  # large level: bitmaps of the compared rows only
            counts = _sampled_counts(g, hyp_ref, hyp_mov, base, moves, exclude, step)
        else:
            ref, mov = _unique_words(g, exclude, hyp_ref, hyp_mov)
            counts = _errors_local(ref, mov, base, moves, True, step)
        frac = _robust_score(counts, _min_valid(lh * lw // step)).reshape(m, kk, len(moves))
        best = frac.argmin(dim=2)  # centre first: ties keep the current shift
        offs = torch.tensor(moves, dtype=torch.long, device=dev)
        cand = base.reshape(m, kk, 2) + offs[best]
        score = frac.gather(2, best[..., None]).squeeze(2)
        if kk > 1 and min(lh, lw) >= _PRUNE_SIDE and level > 0:
            i = score.argmin(dim=1)
            cand, score = cand[rows, i].unsqueeze(1), score[rows, i].unsqueeze(1)
        elif kk > _HALVE_ABOVE and level < top and level > 0:  # below the top: keep the better half
            keep = score.topk(max(_HALVE_ABOVE, kk // 2), dim=1, largest=False, sorted=True).indices
            cand = cand.gather(1, keep[..., None].expand(m, keep.shape[1], 2))
            score = score.gather(1, keep)
    i = score.argmin(dim=1)
    best, score = cand[rows, i], score[rows, i]
    if overlap_medians:  # polish: thresholds at the chosen shift, until no one-pixel move is better
        g = pyr[0]
        g_r, g_m = g.index_select(0, i_ref), g.index_select(0, i_mov)
        offs = torch.tensor(_NINE_CENTRE, dtype=torch.long, device=dev)
        for _ in range(_POLISH):
            ref, mov = _overlap_words(g_r, g_m, best, exclude)
            frac = _robust_score(_errors_local(ref, mov, best, _NINE_CENTRE, True), _min_valid(g[0].numel()))
            j = frac.argmin(dim=1)
            best, score = best + offs[j], frac[rows, j]
            if not bool(j.any()):  # every pair kept its shift: the next round would repeat this one exactly
                break
    return best, score


def _check_exclude(exclude_range: object) -> float:
    v = check_positive(exclude_range, "exclude_range", allow_zero=True)
    if v >= 1:
        raise ConfigError(f"exclude_range: expected a number in [0, 1) (fraction of the 8-bit range), got {exclude_range!r}")
    return v


def _check_args(method, max_bits, exclude_range, max_shift, min_size, candidates, pairs, reference) -> None:
    check_choice(method, "method", MTB_METHODS)
    check_choice(pairs, "pairs", MTB_PAIRS)
    check_int(max_bits, "max_bits", minimum=1, maximum=16)
    _check_exclude(exclude_range)
    check_int(max_shift, "max_shift", minimum=0)
    check_int(min_size, "min_size", minimum=4)
    check_int(candidates, "candidates", minimum=1, maximum=64)
    if reference is not None:
        check_int(reference, "reference")


def _resolve_reference(reference: int | None, frames: int) -> int:
    if reference is None:
        return frames // 2
    return check_int(reference, "reference", minimum=-frames, maximum=frames - 1) % frames


def mtb_shift(
    images: torch.Tensor,
    *,
    method: str = "robust",
    max_bits: int = 6,
    exclude_range: float = 4 / 255,
    max_shift: int = 48,
    min_size: int = 16,
    candidates: int = 8,
    pairs: str = "neighbour",
    reference: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """MTB translation of every frame to the reference frame, with a match quality.

    ``(B, N, C, H, W) -> shifts (B, N, 2) long, quality (B, N) float64``. Same search as :func:`align_mtb`
    (see there for the arguments); ``quality`` is the fraction of compared (non-excluded, overlapping) pixels
    whose bitmaps agree at the returned shift: 1 = perfect, about 0.5 = unrelated frames, 0 = nothing to compare
    (e.g. a constant frame: its shift is then 0 with the robust method). The reference frame gets shift 0 and
    quality 1.

    Returns:
        ``(shifts, quality)``.

    Raises:
        See :func:`align_mtb`.

    Example:
        >>> from torchhdr.testing import synthetic_stack
        >>> s = synthetic_stack(height=96, width=128, frames=3, stops=1.0, shifts=[[3, -2], [0, 0], [-5, 4]])
        >>> shifts, quality = mtb_shift(s.images)
        >>> torch.equal(shifts, s.shifts), bool((quality > 0.9).all())
        (True, True)
    """
    if not images.is_floating_point():
        check_frames(images)  # uint8 codes pass; other dtypes raise
    check_ndim(images, 5, "images", "(B, N, C, H, W)")
    b, n, _, h, w = images.shape
    if n <= 1 or b * h * w == 0:  # nothing to align (N = 0 raises here)
        check_frames(images)
        grey = None
    else:  # value check fused with the grey conversion
        check_choice(method, "method", MTB_METHODS)
        grey = _checked_grey(images, method)
    _check_args(method, max_bits, exclude_range, max_shift, min_size, candidates, pairs, reference)
    dev = images.device
    ref = _resolve_reference(reference, n)
    shifts = torch.zeros(b, n, 2, dtype=torch.long, device=dev)
    quality = torch.ones(b, n, dtype=torch.float64, device=dev)
    others = [i for i in range(n) if i != ref]
    if not others or b == 0 or h == 0 or w == 0:
        return shifts, quality
    if pairs == "reference":
        partner = {i: ref for i in others}
    else:  # each frame against its neighbour towards the reference; shifts accumulate along the chain
        partner = {i: (i + 1 if i < ref else i - 1) for i in others}
    grey = grey.reshape(b * n, h, w)
    exclude = _exclude_levels(exclude_range)
    side = min(h, w)
    if method == "opencv":
        top = min(int(math.log(max(h, w)) / math.log(2.0)) - 1, max_bits - 1)
    else:
        top = 0
        while top < max_bits - 1 and (side >> (top + 1)) >= min_size:
            top += 1
    if top < 0:  # OpenCV runs no level: shift 0
        quality.zero_()[:, ref] = 1.0
        return shifts, quality
    pyr = _pyramid(grey, top, method)
    frame = torch.arange(b, device=dev).mul_(n).unsqueeze(1)  # frame index b * N + n
    # rounds: frames whose partner is solved (the reference, then its neighbours, ...); one round for "reference"
    rounds = [others] if pairs == "reference" else [
        [i for i in others if abs(i - ref) == d] for d in range(1, max(ref, n - 1 - ref) + 1)]
    for group in rounds:
        i_mov = (frame + torch.tensor(group, device=dev)).reshape(-1)
        i_ref = (frame + torch.tensor([partner[i] for i in group], device=dev)).reshape(-1)
        prior = shifts[:, [partner[i] for i in group]].reshape(-1, 2)  # partner's shift to the reference
        if method == "opencv":
            s, frac = _search_opencv(pyr, i_ref, i_mov, exclude)
        else:
            # frame n's shift to the reference, r + s_partner, is searched within max_shift of 0
            s, frac = _search_robust(pyr, i_ref, i_mov, -prior, exclude, max_shift, candidates,
                                     max_shift > _OVERLAP_RATIO * side)
            s = torch.where(torch.isfinite(frac)[:, None], s, -prior)  # nothing to compare: stay at 0
        q = torch.where(torch.isfinite(frac), 1.0 - frac, torch.zeros_like(frac)).clamp_(0.0, 1.0)
        q_prior = quality[:, [partner[i] for i in group]].reshape(-1)
        shifts[:, group] = (s + prior).reshape(b, len(group), 2)
        quality[:, group] = torch.minimum(q, q_prior).reshape(b, len(group))
    return shifts, quality


def align_mtb(
    images: torch.Tensor,
    *,
    method: str = "robust",
    max_bits: int = 6,
    exclude_range: float = 4 / 255,
    max_shift: int = 48,
    min_size: int = 16,
    candidates: int = 8,
    pairs: str = "neighbour",
    reference: int | None = None,
) -> torch.Tensor:
    """Integer translations that align every frame with the reference by median threshold bitmaps (Ward 2003).

    ``(B, N, C, H, W) -> (B, N, 2)`` long ``(dx, dy)``: translating frame ``n`` by ``shifts[b, n]``
    (``out(x, y) = frame(x - dx, y - dy)``, :func:`~torchhdr.align.apply_shifts`) realigns it with the reference,
    the convention of :func:`torchhdr.testing.synthetic_stack` and of OpenCV's ``AlignMTB`` (``shiftMat``). All
    non-reference frames of all stacks are searched at once. Use :func:`mtb_shift` to also get a match quality.

    ``method="opencv", pairs="reference"`` (preset ``opencv``) returns exactly
    ``cv2.AlignMTB(max_bits, exclude_range * 255).calculateShift(grey_ref, grey_n)`` for the grey images
    ``cv2.AlignMTB.process`` makes from the BGR frames. ``method="robust"`` (default) adds an exhaustive top-level
    search over ``+-max_shift`` pixels, XOR fractions instead of counts, ``candidates`` refined hypotheses,
    thresholds over the overlap for small frames and neighbour chaining (module docstring).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` (RGB, grey, or any channel count), float in [0, 1] or uint8
            codes (``255 x``, as read from 8-bit files: no float copy and no value pass; grey levels as
            :func:`mtb_grey`).
        method: ``"robust"`` or ``"opencv"``.
        max_bits: number of pyramid levels at most (OpenCV's ``max_bits``; shifts up to ``2^max_bits - 1`` for
            ``"opencv"``).
        exclude_range: noise band around the median in [0, 1] units (8-bit levels / 255), default OpenCV's 4.
        max_shift: robust only: largest shift of a frame to the reference searched exhaustively at the top level,
            full-resolution pixels (the refinement reaches up to ``2^levels - 1`` further).
        min_size: robust only: the coarsest level keeps at least this many pixels on its short side.
        candidates: robust only: top-level hypotheses refined down the pyramid, the better half kept after each
            level below the top (8: 160/160 frames exact on 40 seeded 512x384 shaken stacks, against 158/160 with
            4 and no halving; 0.9x the time of that at 512x384, the same at 4000x3000).
        pairs: ``"neighbour"``: each frame against its neighbour towards the reference, shifts summed along the
            chain (frames ordered by exposure, as captured); ``"reference"``: every frame against the reference
            (OpenCV's choice).
        reference: reference frame index (negative counts from the end); ``None`` = middle frame ``N // 2``.

    Returns:
        shifts ``(B, N, 2)`` long (reference: 0). A single frame (N = 1) gets shift 0.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack.
        ConfigError: bad arguments (unknown method, non-int levels, reference out of range, ...).

    References:
        G. Ward, "Fast, Robust Image Registration for Compositing High Dynamic Range Photographs from Hand-Held
        Exposures", Journal of Graphics Tools 8(2), 2003; seed 002 (section 3.4.1); OpenCV ``cv::AlignMTB``.

    Example:
        >>> from torchhdr.testing import synthetic_stack
        >>> s = synthetic_stack(height=96, width=128, frames=3, stops=1.0, shifts=[[7, 1], [0, 0], [-2, -6]])
        >>> align_mtb(s.images)[0].tolist()
        [[7, 1], [0, 0], [-2, -6]]
    """
    return mtb_shift(
        images, method=method, max_bits=max_bits, exclude_range=exclude_range, max_shift=max_shift,
        min_size=min_size, candidates=candidates, pairs=pairs, reference=reference,
    )[0]


@register_op(
    "align.mtb",
    inputs=("images",),
    outputs=("shifts",),
    function=align_mtb,
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class AlignMTB(HDROp):
    """Median threshold bitmap alignment (Ward 2003): integer shifts of every frame to the reference.

    ``(B, N, C, H, W) -> (B, N, 2)``; see :func:`align_mtb` for the arguments; preset ``opencv`` reproduces
    ``cv2.AlignMTB``.

    Example:
        >>> op = AlignMTB(method="opencv", max_bits=6)
        >>> op(torch.rand(2, 3, 3, 32, 32)).shape
        torch.Size([2, 3, 2])
    """

    def __init__(
        self,
        *,
        method: str = "robust",
        max_bits: int = 6,
        exclude_range: float = 4 / 255,
        max_shift: int = 48,
        min_size: int = 16,
        candidates: int = 8,
        pairs: str = "neighbour",
        reference: int | None = None,
    ) -> None:
        super().__init__()
        if isinstance(reference, bool) or not (reference is None or isinstance(reference, int)):
            raise ConfigError(f"reference: expected an int frame index or None, got {reference!r}")
        _check_args(method, max_bits, exclude_range, max_shift, min_size, candidates, pairs, reference)
        self._store_config(
            method=method, max_bits=max_bits, exclude_range=float(exclude_range), max_shift=max_shift,
            min_size=min_size, candidates=candidates, pairs=pairs, reference=reference,
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return align_mtb(images, **self.get_config())

