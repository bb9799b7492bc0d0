"""Row / column histogram alignment (Guthier et al.): two 1-D searches instead of one 2-D search.

Each frame is reduced to median threshold form (as in MTB, Ward 2003): pixels more than ``exclude_range`` above
their frame's median are white, more than ``exclude_range`` below are black, the rest are ignored. The column
histograms ``W_x(j)`` / ``B_x(j)`` count the white / black pixels of column ``j`` (the row histograms likewise per
row). The horizontal shift maximises the normalised cross-correlation of the column histograms (seed 003, eq. 9-12)

    ``NCC(s) = C / sqrt(N1 N2)``, ``C = sum_j W_r(j) W_n(j - s) + B_r(j) B_n(j - s)``,
    ``N1 = sum_j W_r(j)^2 + B_r(j)^2``, ``N2 = sum_j W_n(j - s)^2 + B_n(j - s)^2``,

with all three sums over the columns ``j`` where ``j - s`` lies in the frame (the overlap); the vertical shift
likewise from the row histograms. When ``max_shift`` is large for the frame size (over 2% of the short side), the
estimate is refined three times with the medians and histograms taken over the overlap of the current estimate
only (the same scene points in both frames; the fix that also makes the robust MTB work on small frames). Cost: one pass over the pixels plus ``O((H + W) S)`` for ``S`` candidate shifts,
so it suits video rates; it is less robust than MTB for large shifts on small images (the histograms of a shifted
frame also count the columns that enter and leave the view).

Large frames (over ``2^21`` pixels, step ``k = HW // 2^21``, e.g. 5 at 4000x3000) take their histograms from a
uniform subsample: the column histograms count the rows of every ``k``-th band of 64 rows, the row histograms the
columns of every ``k``-th band of 64 columns, thresholded at the median of both samples; only the sampled pixels are
converted to grey (the input value check still reads every value). Bands much wider than the shifts keep the
two frames' samples on mostly the same scene content. Measured on 8 shaken 4000x3000 benchmark stacks
(``scripts/benchmark.py`` scenes, seeds 0-7): 16/16 frames exact, as with full histograms (seeds 0-4: 10/10);
``2^20`` (k = 11) gave 15/16. :func:`row_column_histograms` always counts every pixel.
"""

from __future__ import annotations

import sys

import torch

from ..core.checks import check_choice, check_frames, check_int
from ..core.errors import ConfigError
from ..core.registry import HDROp, register_op
from .mtb import (
    _OVERLAP_RATIO,
    MTB_PAIRS,
    _above_bytes,
    _below_bytes,
    _check_exclude,
    _exclude_levels,
    _grey,
    _grey_codes,
    _median_of,
    _medians,
    _overlap_medians,
    _resolve_reference,
)
from .mtb import _histograms as _frame_histograms

__all__ = ["AlignRowColumn", "align_row_column", "row_column_histograms"]


#: refinement rounds (small frames): thresholds and histograms over the overlap under the current estimate
_ROUNDS = 3


#: frames above this many pixels build their histograms from a uniform subsample (:func:`_sample_step`)
_SAMPLE_PIXELS = 1 << 21
#: large frames: sampled bands of this many rows / columns (much wider than typical shifts, so that the bands of
#: two frames mostly see the same scene content)
_BAND = 64


def _sample_step(h: int, w: int) -> int:
    """Subsampling factor of the histograms of an ``H x W`` frame: 1 up to ``_SAMPLE_PIXELS`` pixels, else
    ``HW // _SAMPLE_PIXELS`` (5 at 4000x3000)."""
    return max(1, (h * w) // _SAMPLE_PIXELS)


def _levels(med: torch.Tensor, exclude: int) -> tuple[torch.Tensor, torch.Tensor]:
    """uint8 bounds ``(M, 1, 1)`` of the exclusion band around the median levels ``med`` ``(M,)``."""
    med = med.reshape(-1, 1, 1)
    return (med + exclude).clamp(max=255).to(torch.uint8), (med - exclude).clamp(0, 255).to(torch.uint8)


def _axis_counts(g: torch.Tensor, hi: torch.Tensor, lo: torch.Tensor, dim: int) -> torch.Tensor:
    """White (``g > hi``) and black (``g < lo``) counts of ``g`` ``(M, H, W)`` uint8 summed over ``dim``:
    ``(M, 2, W)`` for ``dim=1``, ``(M, 2, H)`` for ``dim=2``, float64 (exact integer counts). On CPU the 0 / 1
    bytes come from uint8 arithmetic with scalar levels (:func:`~torchhdr.align.mtb._above_bytes`), several times
    faster than uint8 comparisons with a broadcast level."""
    acc = torch.int32
    if g.device.type == "cpu" and g.shape[0] <= 64:
        white, black = torch.empty_like(g), torch.empty_like(g)
        for i, (h_, l_) in enumerate(zip(hi.reshape(-1).tolist(), lo.reshape(-1).tolist())):
            _above_bytes(g[i], h_, white[i])
            _below_bytes(g[i], l_, black[i])
    else:
        white, black = (g > hi).view(torch.uint8), (g < lo).view(torch.uint8)
    return torch.stack([_byte_sum(white, dim, acc), _byte_sum(black, dim, acc)], dim=1).to(torch.float64)


def _byte_sum(x: torch.Tensor, dim: int, acc: torch.dtype) -> torch.Tensor:
    """Sum of 0 / 1 bytes ``x`` ``(M, H, W)`` over ``dim``. Column sums (``dim=1``) add groups of 255 rows in
    uint8 (exact: at most 255 per group; no widening copy of the bytes), then the group sums in ``acc``. Row
    sums (``dim=2``) of a contiguous ``x`` with ``W % 8 == 0`` add the bytes as int64 words, groups of up to 255
    words (each byte lane then holds at most 255), and the 8 lanes of each group sum at the end."""
    if dim != 1:
        m, h, w = x.shape
        if w % 8 or not x.is_contiguous() or sys.byteorder != "little" or x.numel() == 0:
            return x.sum(dim=dim, dtype=acc)
        words = x.view(torch.int64).reshape(m, h, w // 8)
        total = None
        for i in range(0, w // 8, 255):
            lanes = words[..., i : i + 255].sum(dim=-1).view(torch.uint8).reshape(m, h, 8).sum(dim=-1, dtype=acc)
            total = lanes if total is None else total + lanes
        return total
    parts = [x[:, i : i + 255].sum(dim=1, dtype=torch.uint8).to(torch.int32) for i in range(0, x.shape[1], 255)]
    total = torch.stack(parts).sum(dim=0) if parts else x.new_zeros(x.shape[0], x.shape[2], dtype=torch.int32)
    return total


def _histograms(g: torch.Tensor, exclude: int, med: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(M, H, W)`` uint8 -> row histograms ``(M, 2, H)`` and column histograms ``(M, 2, W)`` (white, black),
    float64 counts (thresholds at ``med`` ``(M,)`` or the frames' own medians)."""
    hi, lo = _levels(_medians(g, "robust") if med is None else med, exclude)
    return _axis_counts(g, hi, lo, 2), _axis_counts(g, hi, lo, 1)


def _band_grey(images: torch.Tensor, dim: int, step: int) -> torch.Tensor:
    """Grey levels (:func:`~torchhdr.align.mtb_grey`) of every ``step``-th band of ``_BAND`` rows (``dim=3``) or
    columns (``dim=4``) of ``images``, concatenated along that dim: ``(B, N, H', W)`` or ``(B, N, H, W')`` uint8.
    Each band is converted from a view, so only the sampled pixels are read."""
    length = images.shape[dim]
    starts = range(0, length, step * _BAND)
    if images.dtype != torch.uint8:
        return torch.cat([_grey(images.narrow(dim, i, min(_BAND, length - i)), "robust") for i in starts],
                         dim=dim - 1)
    b, n, c, h, w = images.shape  # uint8 codes: each band's grey written in place
    if len(starts) > 1 and starts[-1] + _BAND <= length and images.is_contiguous():
        # every band full: one strided view (..., bands, _BAND) of all of them, converted in one sweep
        nb = len(starts)
        st = images.stride()
        if dim == 3:
            view = images.as_strided((b, n, c, nb, _BAND, w), (st[0], st[1], st[2], step * _BAND * w, w, 1))
            out = torch.empty(b, n, nb, _BAND, w, dtype=torch.uint8, device=images.device)
            return _grey_codes(view, "robust", out=out).reshape(b, n, nb * _BAND, w)
        view = images.as_strided((b, n, c, h, nb, _BAND), (st[0], st[1], st[2], w, step * _BAND, 1))
        return _grey_codes(view, "robust").reshape(b, n, h, nb * _BAND)
    size = sum(min(_BAND, length - i) for i in starts)
    out = torch.empty(b, n, size if dim == 3 else h, w if dim == 3 else size, dtype=torch.uint8,
                      device=images.device)
    at = 0
    for i in starts:
        k = min(_BAND, length - i)
        _grey_codes(images.narrow(dim, i, k), "robust", out=out.narrow(dim - 1, at, k))
        at += k
    return out


def _sampled_histograms(images: torch.Tensor, exclude: int, step: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Row and column histograms ``(M, 2, H)``, ``(M, 2, W)`` of large frames from a uniform subsample: the
    column histograms count the rows of every ``step``-th band of ``_BAND`` rows, the row histograms the columns
    of every ``step``-th band of ``_BAND`` columns (``1 / step`` of each), both thresholded at the median of the two
    samples together; the grey image of the other pixels is never computed. NCC is invariant to the scale of the
    histograms, so the counts are used as they are."""
    b, n, _, h, w = images.shape
    m = b * n
    g_rows = _band_grey(images, 3, step).reshape(m, -1, w)  # (M, h', W)
    g_cols = _band_grey(images, 4, step).reshape(m, h, -1)  # (M, H, w')
    hist = _frame_histograms(g_rows) + _frame_histograms(g_cols)
    med = _median_of(hist, "robust", g_rows[0].numel() + g_cols[0].numel())
    hi, lo = _levels(med, exclude)
    return _axis_counts(g_cols, hi, lo, 2), _axis_counts(g_rows, hi, lo, 1)


def _overlap_histograms(g: torch.Tensor, est: torch.Tensor, exclude: int, moving: bool):
    """Row and column histograms ``(M, 2, H)``, ``(M, 2, W)`` of ``g`` ``(M, H, W)`` over the pixels that overlap
    the other frame under the shifts ``est`` ``(M, 2)``, thresholded at the median of that overlap."""
    h, w = g.shape[-2:]
    hi, lo = _levels(_overlap_medians(g, est, moving), exclude)
    sgn = 1 if moving else -1
    px = torch.arange(w, device=g.device) + sgn * est[:, 0:1]
    py = torch.arange(h, device=g.device) + sgn * est[:, 1:2]
    ok = ((py >= 0) & (py < h)).unsqueeze(-1) & ((px >= 0) & (px < w)).unsqueeze(-2)
    both = torch.stack([(g > hi) & ok, (g < lo) & ok], dim=1)  # (M, 2, H, W)
    return both.sum(dim=3, dtype=torch.int32).to(torch.float64), both.sum(dim=2, dtype=torch.int32).to(torch.float64)


def row_column_histograms(
    images: torch.Tensor, *, exclude_range: float = 4 / 255
) -> tuple[torch.Tensor, torch.Tensor]:
    """Guthier et al.'s row and column histograms of the median threshold bitmaps of every frame.

    ``(B, N, C, H, W) -> rows (B, N, 2, H), columns (B, N, 2, W)`` float64: channel 0 counts the white pixels
    (grey more than ``exclude_range`` above the frame's median, BT.601 8-bit grey as in
    :func:`~torchhdr.align.mtb_grey`), channel 1 the black ones (more than ``exclude_range`` below).

    Args:
        images: exposure stack ``(B, N, C, H, W)``, float in [0, 1] or uint8 codes (``255 x``; no value pass).
        exclude_range: noise band around the median in [0, 1] units (rounded to 8-bit levels).

    Returns:
        ``(rows, columns)`` histograms.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack. ConfigError: bad ``exclude_range``.

    References:
        B. Guthier, S. Kopf, W. Effelsberg, "Histogram-based image registration for real-time high dynamic range
        videos", ICIP 2010; seed 003 (section 5.2).

    Example:
        >>> x = torch.linspace(0, 1, 64).reshape(1, 1, 1, 8, 8)
        >>> rows, cols = row_column_histograms(x)
        >>> rows[0, 0, 0].tolist(), cols[0, 0, 0].tolist()
        ([0.0, 0.0, 0.0, 0.0, 8.0, 8.0, 8.0, 8.0], [4.0, 4.0, 4.0, 4.0, 4.0, 4.0, 4.0, 4.0])
    """
    check_frames(images)
    _check_exclude(exclude_range)
    b, n, _, h, w = images.shape
    rows, cols = _histograms(_grey(images, "robust").reshape(b * n, h, w), _exclude_levels(exclude_range))
    return rows.reshape(b, n, 2, h), cols.reshape(b, n, 2, w)


def _ncc_shift(ref: torch.Tensor, mov: torch.Tensor, centre: torch.Tensor, radius: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Best 1-D shift ``(M,)`` (and its NCC) of ``mov`` ``(M, 2, L)`` to ``ref`` within ``centre +- radius``:
    ``mov(j - s) ~ ref(j)``, sums over the overlap. ``C`` for all lags at once by FFT cross-correlation, ``N1`` /
    ``N2`` from prefix sums of the squares: ``O(L log L)`` per pair. Ties prefer the shift nearest the centre."""
    m, _, length = ref.shape
    dev = ref.device
    offs = torch.arange(-radius, radius + 1, device=dev)
    offs = offs[offs.abs().argsort(stable=True)]  # nearest first: argmax keeps the first maximum
    s = centre.unsqueeze(1) + offs  # (M, S)
    inside = s.abs() < length
    n_fft = 2 * length
    spec = torch.fft.rfft(ref, n=n_fft) * torch.fft.rfft(mov, n=n_fft).conj()
    corr = torch.fft.irfft(spec, n=n_fft).sum(dim=1)  # (M, 2L): corr[k] = sum_j ref(j) mov(j - k), k mod 2L
    c = corr.gather(1, torch.remainder(s, n_fft).clamp(max=n_fft - 1))
    zero = torch.zeros(m, 1, dtype=ref.dtype, device=dev)
    p1 = torch.cat([zero, (ref * ref).sum(dim=1).cumsum(dim=1)], dim=1)  # (M, L + 1)
    p2 = torch.cat([zero, (mov * mov).sum(dim=1).cumsum(dim=1)], dim=1)
    lo1, hi1 = s.clamp(0, length), (length + s).clamp(0, length)  # reference columns j with j - s inside
    lo2, hi2 = (-s).clamp(0, length), (length - s).clamp(0, length)  # moving columns i = j - s
    n1 = p1.gather(1, hi1) - p1.gather(1, lo1)
    n2 = p2.gather(1, hi2) - p2.gather(1, lo2)
    den = (n1 * n2).clamp_min(0).sqrt()
    ok = inside & (den > 0)
    ncc = torch.where(ok, c / den.clamp_min(torch.finfo(den.dtype).tiny), torch.full_like(c, -1.0))
    best = ncc.argmax(dim=1)
    rows = torch.arange(m, device=dev)
    return s[rows, best], ncc[rows, best]


def _ncc_direct(ref: torch.Tensor, mov: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Reference implementation of the NCC of :func:`_ncc_shift` at shifts ``s`` ``(M, S)`` (tests)."""
    m, _, length = ref.shape
    j = torch.arange(length, device=ref.device)
    src = j.reshape(1, 1, -1) - s.unsqueeze(-1)  # (M, S, L)
    okf = ((src >= 0) & (src < length)).unsqueeze(2).to(ref.dtype)
    idx = src.clamp(0, length - 1).unsqueeze(2).expand(m, s.shape[1], 2, length)
    moved = torch.gather(mov.unsqueeze(1).expand(m, s.shape[1], 2, length), 3, idx) * okf
    r = ref.unsqueeze(1) * okf
    c = (r * moved).sum(dim=(2, 3))
    den = ((r * r).sum(dim=(2, 3)) * (moved * moved).sum(dim=(2, 3))).sqrt()
    return torch.where(den > 0, c / den.clamp_min(torch.finfo(den.dtype).tiny), torch.full_like(c, -1.0))


def align_row_column(
    images: torch.Tensor,
    *,
    exclude_range: float = 4 / 255,
    max_shift: int = 48,
    pairs: str = "neighbour",
    reference: int | None = None,
) -> torch.Tensor:
    """Integer translations of every frame to the reference by row / column histogram NCC (Guthier et al.).

    ``(B, N, C, H, W) -> (B, N, 2)`` long ``(dx, dy)``, the convention of :func:`~torchhdr.align.align_mtb`
    (translate frame ``n`` by its shift to realign it). ``dx`` maximises the NCC of the column histograms, ``dy``
    that of the row histograms (:func:`row_column_histograms`; formulas in the module docstring), each searched
    exhaustively over ``+-max_shift``. Batched over stacks and frames. With ``pairs="neighbour"`` each frame is
    matched with its neighbour towards the reference (frames ordered by exposure: neighbours look most alike)
    and the shifts are summed along the chain, each frame's total kept within ``max_shift``; ``"reference"``
    matches every frame with the reference directly. Frames without white or black pixels get shift 0.
    Frames over ``2^21`` pixels use histograms of a uniform band subsample (module docstring).

    Args:
        images: exposure stack ``(B, N, C, H, W)``, float in [0, 1] or uint8 codes (``255 x``; no value pass).
        exclude_range: noise band around the median in [0, 1] units.
        max_shift: search radius in pixels (each frame's shift to the reference).
        pairs: ``"neighbour"`` or ``"reference"``.
        reference: reference frame (negative counts from the end); ``None`` = middle frame ``N // 2``.

    Returns:
        shifts ``(B, N, 2)`` long (reference: 0).

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack. ConfigError: bad arguments.

    References:
        B. Guthier, S. Kopf, W. Effelsberg, "Histogram-based image registration for real-time high dynamic range
        videos", ICIP 2010; seed 003 (section 5.2, eq. 7-12); G. Ward 2003 (median threshold bitmaps).

    Example:
        >>> from torchhdr.testing import synthetic_stack
        >>> s = synthetic_stack(height=96, width=128, frames=3, stops=1.0, shifts=[[5, 2], [0, 0], [-3, -4]])
        >>> align_row_column(s.images)[0].tolist()
        [[5, 2], [0, 0], [-3, -4]]
    """
    check_frames(images)
    _check_args(exclude_range, max_shift, pairs, reference)
    b, n, _, h, w = images.shape
    dev = images.device
    ref = _resolve_reference(reference, n)
    shifts = torch.zeros(b, n, 2, dtype=torch.long, device=dev)
    others = [i for i in range(n) if i != ref]
    if not others or b == 0 or h == 0 or w == 0:
        return shifts
    exclude = _exclude_levels(exclude_range)
    small = max_shift > _OVERLAP_RATIO * min(h, w)  # large shifts for the size: overlap thresholds (as MTB)
    step = 1 if small else _sample_step(h, w)
    if step > 1:  # large frames: histograms of a uniform subsample
        rows, cols = _sampled_histograms(images, exclude, step)
    else:
        g = _grey(images, "robust").reshape(b * n, h, w)
        rows, cols = _histograms(g, exclude)  # full histograms (M, 2, H) / (M, 2, W)
    frame = torch.arange(b, device=dev).mul_(n).unsqueeze(1)
    if pairs == "reference":
        partner = {i: ref for i in others}
        rounds = [others]
    else:
        partner = {i: (i + 1 if i < ref else i - 1) for i in others}
        rounds = [[i for i in others if abs(i - ref) == d] for d in range(1, max(ref, n - 1 - ref) + 1)]
    for group in rounds:
        par = [partner[i] for i in group]
        i_mov = (frame + torch.tensor(group, device=dev)).reshape(-1)
        i_ref = (frame + torch.tensor(par, device=dev)).reshape(-1)
        prior = shifts[:, par].reshape(-1, 2)
        cx, cy = -prior[:, 0], -prior[:, 1]
        # 1. full histograms; 2. (large shifts for the frame size) again over the overlap of the estimate
        sx, nx = _ncc_shift(cols.index_select(0, i_ref), cols.index_select(0, i_mov), cx, max_shift)
        sy, ny = _ncc_shift(rows.index_select(0, i_ref), rows.index_select(0, i_mov), cy, max_shift)
        for _ in range(_ROUNDS if small else 0):  # thresholds and histograms over the exact overlap
            est = torch.stack([sx, sy], dim=1)
            (rr, cr), (rm, cm) = (_overlap_histograms(g.index_select(0, i), est, exclude, mv)
                                  for i, mv in ((i_ref, False), (i_mov, True)))
            sx, nx = _ncc_shift(cr, cm, cx, max_shift)
            sy, ny = _ncc_shift(rr, rm, cy, max_shift)
            if torch.equal(torch.stack([sx, sy], dim=1), est):  # unchanged: a further round would repeat this one
                break
        rel = torch.stack([torch.where(nx > -1, sx, cx), torch.where(ny > -1, sy, cy)], dim=1)
        shifts[:, group] = (rel + prior).reshape(b, len(group), 2)
    return shifts


def _check_args(exclude_range, max_shift, pairs, reference) -> None:
    _check_exclude(exclude_range)
    check_int(max_shift, "max_shift", minimum=0)
    check_choice(pairs, "pairs", MTB_PAIRS)
    if reference is not None:
        check_int(reference, "reference")


@register_op(
    "align.row_column",
    inputs=("images",),
    outputs=("shifts",),
    function=align_row_column,
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class AlignRowColumn(HDROp):
    """Row / column histogram alignment (Guthier et al.): fast integer shifts of every frame to the reference.

    ``(B, N, C, H, W) -> (B, N, 2)``; see :func:`align_row_column` for the arguments.

    Example:
        >>> op = AlignRowColumn(max_shift=16)
        >>> op(torch.rand(2, 3, 3, 32, 32)).shape
        torch.Size([2, 3, 2])
    """

    def __init__(
        self,
        *,
        exclude_range: float = 4 / 255,
        max_shift: int = 48,
        pairs: str = "neighbour",
        reference: int | None = None,
    ) -> None:
        super().__init__()
        if isinstance(reference, bool) or not (reference is None or isinstance(reference, int)):
            raise ConfigError(f"reference: expected an int frame index or None, got {reference!r}")
        _check_args(exclude_range, max_shift, pairs, reference)
        self._store_config(exclude_range=float(exclude_range), max_shift=max_shift, pairs=pairs, reference=reference)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return align_row_column(images, **self.get_config())
