"""Median threshold bitmap alignment with a small rotation (Ward 2003 + the rotation search of Grosch 2006 /
Jacobs et al. 2008), batched over stacks, frames and candidate angles.

Hand-held brackets also roll the camera a little. Grosch (2006) and Jacobs et al. (2008) extend Ward's pyramid:
at each level the translation is refined by the best of the 9 one-pixel moves AND the rotation by the best of a few
angles around the current estimate, the angle step shrinking from level to level; the score stays the XOR count
of the median threshold bitmaps over the pixels outside the exclusion band.

Transform model (``c = ((W - 1) / 2, (H - 1) / 2)`` the image centre, ``R(a)`` the rotation matrix
``[[cos a, -sin a], [sin a, cos a]]`` in pixel coordinates, ``s = (dx, dy)``)::

    aligned_n(p) = frame_n(R(a) (p - s - c) + c)       i.e.  H = [[R(a), c - R(a) (s + c)], [0, 0, 1]]

so ``a = 0`` is exactly :func:`~torchhdr.align.align_mtb`'s translation ``s`` (``apply_shifts``) and ``H`` maps
reference pixel coordinates to frame ``n`` (the :func:`~torchhdr.align.warp_homography` convention, ``align.warp``
with ``transform: homography``). In the search ``s`` is an integer number of pixels of the current level: every
candidate angle is applied once to the moving frame's grey image (bilinear, rounded back to 8 bits, about the
level's own centre, which is the same point as ``c``), the rotated grey image is thresholded, and the 9 moves are
word shifts of its packed bitmaps (the bit-packed XOR / popcount counts of :mod:`torchhdr.align.mtb`). Pixels
rotated in from outside the frame are never compared.

Search (all frames of all stacks at the same distance from the reference at once: one round for
``pairs="reference"``; with ``pairs="neighbour"`` each frame is matched with its neighbour towards the reference,
warped into the reference view by the neighbour's transform found in the previous round, so every frame's own
transform is searched within ``max_shift`` / ``max_angle`` of the identity):

1. coarsest level (short side >= ``min_size``, default 32: rotations are invisible on smaller levels): every angle
   of the grid ``-max_angle .. max_angle`` (step ``angle_step``) x every translation within ``max_shift``
   (exhaustive, like the robust :func:`~torchhdr.align.align_mtb`), XOR fraction at global medians; the
   ``candidates`` best well-separated translations (each with its best angle) go on. Where that grid is large
   (small frames with a large ``max_shift``: over 2^20 counted words per pair), the translations are searched without
   rotation first (a small rotation moves the coarse corners by a pixel or two), then the angle grid x the 5x5
   neighbourhood of each of the ``candidates`` best;
2. every level, coarse to fine: 9 moves x 5 angles ``a + k delta`` (``k = -2 .. 2``), ``delta`` = the angle that
   moves the level's corners by half a pixel (so it halves from level to level); both frames thresholded at their
   medians over the overlap of the hypothesis (the shift and the rotated corners change what the frames share);
   score: the robust XOR fraction of :func:`~torchhdr.align.align_mtb` (ties keep the current estimate); levels
   above 2^18 pixels are scored on every k-th row (and the rows next to them, for the vertical moves), so only
   those rows are rotated;
3. full resolution polish: 9 moves x 3 angles, the angle step halved after every step that stayed, until it is
   below ``min_angle_step``.

Measured on rotated synthetic stacks (``python -m tests.align.test_mtb_rotation``: a larger ``synthetic_stack``
warped per frame by a random rotation in +-3 degrees about the centre + integer shift in +-16 px, cropped,
quantised to 8 bits; 20 stacks, N = 3, 1 stop apart; 2-core CPU, one thread): 512x384: angle error mean 0.009,
max 0.035 degrees; corner error mean 0.05, max 0.20 px; every shift exact (also with 2 stops, and N = 5: max
0.08 degrees, 0.48 px); 256x192: angle error mean 0.028, max 0.11 degrees, corner error max 0.34 px; 160x120
(max_shift 48): max 0.22 degrees, 0.44 px. Run time 5-7x :func:`~torchhdr.align.align_mtb` from 256x192 to
1024x768, 2x at 160x120, 4-5x at 4000x3000 (two 4x upsampled 1000x750 stacks: angle errors <= 0.02 degrees,
corner errors <= 0.9 px). Hard case: the darkest frame of N = 5 frames 2 stops apart (4 stops below the
reference, a quarter of its pixels at grey <= 5): at 256x192 6 of its 20 estimates have corner errors of
1.1-2.6 px (angle errors up to 0.6 degrees; the XOR score itself prefers them to the truth).
"""

from __future__ import annotations

import math

import torch

from ..core.checks import (
    check_choice,
    check_float,
    check_int,
    check_ndim,
    check_positive,
    check_stack,
)
from ..core.errors import ConfigError, ShapeError
from ..core.numerics import codes_to_float
from ..core.registry import HDROp, register_op
from .mtb import (
    _LOCAL_TOP,
    _NINE_CENTRE,
    _PRUNE_SIDE,
    MTB_PAIRS,
    _check_exclude,
    _checked_grey,
    _errors,
    _exclude_levels,
    _fraction,
    _medians,
    _min_valid,
    _pack,
    _popcount_sum,
    _pyramid,
    _resolve_reference,
    _robust_score,
    _shift_small,
    _threshold,
)

__all__ = ["AlignMTBRotation", "align_mtb_rotation", "mtb_rotation", "rotation_homography"]

#: angle candidates of every refinement step, in units of the level's angle step (current angle first: ties keep it)
_ANGLE_OFFSETS = (0, -1, 1, -2, 2)
#: angle candidates of the full-resolution polish steps
_POLISH_OFFSETS = (0, -1, 1)
#: coarsest level: the exhaustive angle x translation search runs when it counts at most this many words per pair
#: (else translations first, then angles around the best ones)
_TOP_WORDS = 1 << 20
#: edge tolerance (pixels) of the inside test of rotated samples
_EDGE_EPS = 1e-3
#: pixels scored per level at most (every k-th row above it: each candidate angle costs one bilinear warp of the
#: sampled rows and their neighbours)
_SAMPLE_PIXELS = 1 << 18
#: the overlap medians are taken from a regular subsample of at most about this many pixels per frame
_MEDIAN_PIXELS = 1 << 18


def rotation_homography(params: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Homographies of rotations about the image centre followed by translations, in the warp convention.

    ``(..., 3) -> (..., 3, 3)``: ``params[..., :] = (dx, dy, angle)`` (pixels, pixels, degrees) gives
    ``H = [[R(a), c - R(a) (s + c)], [0, 0, 1]]`` with ``c = ((W - 1) / 2, (H - 1) / 2)``, so that
    ``warp_homography(frame, H)(p) = frame(R(a) (p - s - c) + c)`` (for ``a = 0``: ``apply_shifts`` by ``s``).

    Args:
        params: float ``(..., 3)`` ``(dx, dy, angle_degrees)``.
        height: image height ``H`` in pixels.
        width: image width ``W`` in pixels.

    Returns:
        float ``(..., 3, 3)`` homographies (dtype of ``params``).

    Raises:
        DTypeError / ShapeError: ``params`` not float ``(..., 3)``. ConfigError: bad sizes.

    Example:
        >>> rotation_homography(torch.tensor([2.0, -1.0, 0.0]), 4, 6).tolist()
        [[1.0, 0.0, -2.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]]
    """
    check_float(params, "params")
    if params.dim() < 1 or params.shape[-1] != 3:
        raise ShapeError(f"params: expected (..., 3) (dx, dy, angle), got shape {tuple(params.shape)}")
    check_int(height, "height", minimum=0)
    check_int(width, "width", minimum=0)
    return _homography(params[..., 0], params[..., 1], params[..., 2], height, width)


def _homography(dx: torch.Tensor, dy: torch.Tensor, angle: torch.Tensor, h: int, w: int) -> torch.Tensor:
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    rad = torch.deg2rad(angle)
    cos, sin = torch.cos(rad), torch.sin(rad)
    ux, uy = dx + cx, dy + cy
    one, zero = torch.ones_like(cos), torch.zeros_like(cos)
    rows = [
        torch.stack([cos, zero - sin, cx - (cos * ux - sin * uy)], dim=-1),  # no -0.0
        torch.stack([sin, cos, cy - (sin * ux + cos * uy)], dim=-1),
        torch.stack([zero, zero, one], dim=-1),
    ]
    return torch.stack(rows, dim=-2)


# --------------------------------------------------------------------------------------------------------------
# rotated grey images and their scores


def _rotate(g: torch.Tensor, shift: torch.Tensor, angle: torch.Tensor, cx: float, cy: float,
            rows: torch.Tensor | None = None):
    """Bilinear ``out(p) = g(R(a) (p - s - c) + c)`` of uint8 frames ``g`` ``(P, H, W)`` for shifts ``(P, 2)``
    and angles ``(P,)`` (degrees), rounded to uint8, at the output rows ``rows`` (``(R,)`` long, may lie outside
    ``0 .. H - 1``; default all rows); returns it and the inside mask, ``(P, R, W)`` each."""
    p, h, w = g.shape
    dev = g.device
    work = torch.float32
    rad = torch.deg2rad(angle.to(torch.float64))
    cos, sin = torch.cos(rad).to(work).view(p, 1, 1), torch.sin(rad).to(work).view(p, 1, 1)
    ys = torch.arange(h, device=dev) if rows is None else rows
    nr = ys.shape[0]
    xs = torch.arange(w, device=dev, dtype=work).view(1, 1, w) - (shift[:, 0].to(work).view(p, 1, 1) + cx)
    ys = ys.to(work).view(1, nr, 1) - (shift[:, 1].to(work).view(p, 1, 1) + cy)
    px = (cos * xs - sin * ys).add_(cx)  # (P, R, W)
    py = (sin * xs + cos * ys).add_(cy)
    inside = (px >= -_EDGE_EPS) & (px <= w - 1 + _EDGE_EPS) & (py >= -_EDGE_EPS) & (py <= h - 1 + _EDGE_EPS)
    px.clamp_(0, w - 1)
    py.clamp_(0, h - 1)
    x0 = px.floor().clamp_(max=max(w - 2, 0))
    y0 = py.floor().clamp_(max=max(h - 2, 0))
    fx = px.sub_(x0)  # in [0, 1]
    fy = py.sub_(y0)
    idx = (y0.long() * w).add_(x0.long()).reshape(p, nr * w)
    del x0, y0
    flat = g.reshape(p, h * w)
    ox, oy = (1 if w > 1 else 0), (w if h > 1 else 0)

    def tap(off: int) -> torch.Tensor:  # uint8 gather (no float copy of the frame), then float
        return torch.gather(flat, 1, idx + off if off else idx).reshape(p, nr, w).to(work)

    top = torch.lerp(tap(0), tap(ox), fx)
    bottom = torch.lerp(tap(oy), tap(oy + ox), fx)
    out = torch.lerp(top, bottom, fy).add_(0.5).floor_().clamp_(0, 255).to(torch.uint8)
    return out, inside


def _sample_rows(h: int, w: int, device) -> tuple[torch.Tensor, torch.Tensor, dict[int, torch.Tensor]]:
    """Rows scored at a ``h x w`` level (every ``k``-th row above ``_SAMPLE_PIXELS`` pixels, as in the robust MTB): the
    reference rows ``r`` ``(R,)``, the moving-frame rows the vertical moves need (``r - 1, r, r + 1``, sorted,
    unique) ``(U,)``, and for each move ``dy`` in (-1, 0, 1) the positions of the rows ``r - dy`` among them."""
    r = torch.arange(0, h, max(1, (h * w) // _SAMPLE_PIXELS), device=device)
    u = torch.unique(torch.cat([r - 1, r, r + 1]))
    return r, u, {dy: torch.searchsorted(u, r - dy) for dy in (-1, 0, 1)}


def _masked_medians(g: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Median level of each frame ``g`` ``(P, H, W)`` uint8 over ``mask`` (a regular subsample of large
    frames): ``(P,)`` int64 (0 where the mask is empty)."""
    p, h, w = g.shape
    step = max(1, math.ceil(math.sqrt(h * w / float(_MEDIAN_PIXELS))))
    gs, ok = g[:, ::step, ::step], mask[:, ::step, ::step]
    offs = torch.arange(p, device=g.device).mul_(257).view(p, 1, 1)
    idx = torch.where(ok, gs.to(torch.int64), torch.full_like(gs, 256, dtype=torch.int64)) + offs
    hist = torch.bincount(idx.reshape(-1), minlength=257 * p).reshape(p, 257)[:, :256]
    total = hist.sum(dim=1, keepdim=True)
    return (hist.cumsum(dim=1) < (total + 1) // 2).sum(dim=1)


def _score_moves(g_ref: torch.Tensor, in_ref: torch.Tensor, g_mov: torch.Tensor, base: torch.Tensor,
                 angle: torch.Tensor, exclude: int, centre: tuple[float, float], rows) -> torch.Tensor:
    """Robust XOR fractions ``(P, 9)`` of the hypotheses ``(base shift, angle)`` of the frames ``g_mov``
    ``(P, H, W)`` against the (warped) partners ``g_ref`` with their inside masks ``in_ref`` (``(P, R, W)``, the
    reference rows of :func:`_sample_rows` ``rows``), moved by the 9 one-pixel moves (``out(p) = rotated(p -
    move)``: rows from the rotated rows ``r - dy``, columns by word shifts); both frames thresholded at their
    medians over the overlap of the hypothesis."""
    r, u, pos = rows
    warped, inside = _rotate(g_mov, base, angle, *centre, rows=u)  # (P, U, W)
    both = inside.index_select(1, pos[0]) & in_ref
    tr, er = _threshold(g_ref, _masked_medians(g_ref, both), exclude)
    tm, em = _threshold(warped, _masked_medians(warped.index_select(1, pos[0]), both), exclude)
    er &= in_ref
    em &= inside
    rt, re, ri = _pack(tr), _pack(er), _pack(in_ref)  # (P, R, K)
    words = (_pack(tm), _pack(em), _pack(inside))  # (P, U, K)
    by_dy = {dy: [x.index_select(1, pos[dy]) for x in words] for dy in (-1, 0, 1)}
    counts = ([], [], [], [])
    for dx, dy in _NINE_CENTRE:
        st, se, si = (_shift_small(x, dx, 0) for x in by_dy[dy])
        diff = st ^ rt
        se &= re
        si &= ri
        for out, x in zip(counts, (diff & se, se, diff & si, si)):
            out.append(_popcount_sum(x))
    return _robust_score(tuple(torch.stack(c, dim=1) for c in counts), _min_valid(r.shape[0] * g_mov.shape[-1]))


def _refine(g_ref: torch.Tensor, in_ref: torch.Tensor, g_mov: torch.Tensor, base: torch.Tensor,
            angle: torch.Tensor, delta: torch.Tensor, exclude: int, centre: tuple[float, float], rows,
            max_angle: float, offsets: tuple[int, ...] = _ANGLE_OFFSETS):
    """One refinement step of every hypothesis: the best of 9 moves x the angles ``angle + k delta`` (clamped to
    ``+-max_angle``). Returns the new shifts ``(P, 2)``, angles ``(P,)``, scores ``(P,)`` and whether the
    estimate moved."""
    ks = torch.tensor(offsets, dtype=delta.dtype, device=base.device)
    cands = (angle[:, None] + ks * delta[:, None]).clamp_(-max_angle, max_angle)  # (P, A)
    fracs = [_score_moves(g_ref, in_ref, g_mov, base, cands[:, j], exclude, centre, rows) for j in range(len(offsets))]
    frac = torch.stack(fracs, dim=1).reshape(base.shape[0], -1)  # (P, A * 9), current estimate first
    best = frac.argmin(dim=1)
    moves = torch.tensor(_NINE_CENTRE, dtype=torch.long, device=base.device)
    shift = base + moves[best % len(_NINE_CENTRE)]
    new_angle = cands.gather(1, (best // len(_NINE_CENTRE))[:, None]).squeeze(1)
    return shift, new_angle, frac.gather(1, best[:, None]).squeeze(1), best != 0


def _partner_view(g: torch.Tensor, i_ref: torch.Tensor, prior: torch.Tensor, level: int, centre, rows=None):
    """The partner frames of ``level`` warped into the reference view by their estimated transforms ``prior``
    ``(M, 3)`` (full-resolution ``(dx, dy, angle)``; identity for the reference itself: an exact copy), at the
    output rows ``rows`` (default all)."""
    return _rotate(g.index_select(0, i_ref), prior[:, :2] / float(1 << level), prior[:, 2], *centre, rows=rows)


def _level_centre(h: int, w: int, level: int) -> tuple[float, float]:
    """The full-resolution centre ``((W - 1) / 2, (H - 1) / 2)`` in the pixel coordinates of ``level`` (2x2 mean
    pyramid: full pixel ``x`` = ``2^l (x_l + 0.5) - 0.5``)."""
    s = float(1 << (level + 1))
    return w / s - 0.5, h / s - 0.5


#: refinement angle step of a level: the angle that moves the level's corners by this many pixels
_CORNER_STEP = 0.5


def _level_step(h: int, w: int) -> float:
    """Angle step (degrees) of a ``h x w`` level: ``_CORNER_STEP`` pixels at the corners."""
    return math.degrees(_CORNER_STEP / max(1.0, 0.5 * math.hypot(h - 1, w - 1)))


def _angle_grid(max_angle: float, step: float, device) -> torch.Tensor:
    k = math.floor(max_angle / step + 1e-9)
    vals = [0.0] + [sgn * i * step for i in range(1, k + 1) for sgn in (-1.0, 1.0)]  # small angles first
    return torch.tensor(vals, dtype=torch.float64, device=device)


def _top_candidates(score: torch.Tensor, grid: torch.Tensor, k: int) -> torch.Tensor:
    """Indices ``(M, k)`` of the ``k`` best translations by ``score`` ``(M, Q)`` (grid ``(Q, 2)``), each at
    Chebyshev distance >= 2 from the better ones; missing ones repeat the best."""
    f = score.clone()
    picks, oks = [], []
    for _ in range(k):
        i = f.argmin(dim=1)
        picks.append(i)
        oks.append(torch.isfinite(f.gather(1, i[:, None]).squeeze(1)))
        near = (grid.unsqueeze(0) - grid[i].unsqueeze(1)).abs().amax(dim=-1) <= 1  # (M, Q)
        f = f.masked_fill(near, float("inf"))
    idx, ok = torch.stack(picks, dim=1), torch.stack(oks, dim=1)
    return torch.where(ok, idx, idx[:, :1])


def _search(pyr: list[torch.Tensor], i_ref: torch.Tensor, i_mov: torch.Tensor, prior: torch.Tensor,
            full_hw: tuple[int, int], exclude: int, max_shift: int, max_angle: float, angle_step: float,
            min_angle_step: float, candidates: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Shifts ``(M, 2)`` long, angles ``(M,)`` float64 and scores ``(M,)`` of the frames ``i_mov`` to the
    reference view, matched against their partners ``i_ref`` warped by the partners' transforms ``prior``."""
    h, w = full_hw
    top = len(pyr) - 1
    m = i_ref.shape[0]
    dev = i_ref.device
    rows = torch.arange(m, device=dev)
    # 1. coarsest level: every angle of the grid x every translation within max_shift; where that is large
    # (small frames, large max_shift), translations without rotation first (a small rotation moves the coarse
    # corners by a pixel or two), then the angle grid x the 5x5 neighbourhoods of the best translations
    g = pyr[top]
    lh, lw = g.shape[-2:]
    centre = _level_centre(h, w, top)
    radius = -(-max_shift // (1 << top)) + 1
    r = torch.arange(-radius, radius + 1, device=dev)
    grid = torch.stack(torch.meshgrid(r, r, indexing="xy"), dim=-1).reshape(-1, 2)
    grid = grid[grid.abs().amax(dim=1).argsort(stable=True)]  # (Q, 2), small shifts first
    angles = _angle_grid(max_angle, angle_step, dev)
    a = angles.shape[0]
    min_valid = _min_valid(lh * lw)
    g_ref, in_ref = _partner_view(g, i_ref, prior, top, centre)
    tr, er = _threshold(g_ref, _masked_medians(g_ref, in_ref), exclude)
    er &= in_ref
    ref = (_pack(tr), _pack(er))
    g_mov = g.index_select(0, i_mov)
    med_mov = _medians(g_mov, "robust")
    warped, inside = _rotate(g_mov.repeat_interleave(a, dim=0), torch.zeros(m * a, 2, device=dev),
                             angles.repeat(m), *centre)
    tm, em = _threshold(warped, med_mov.repeat_interleave(a), exclude)
    em &= inside
    rotated = (_pack(tm), _pack(em))
    ref_a = tuple(x.repeat_interleave(a, dim=0) for x in ref)
    if a * grid.shape[0] * ref[0][0].numel() <= _TOP_WORDS:  # per pair: batched == per stack
        err, valid = _errors(ref_a, rotated, grid.unsqueeze(0).expand(m * a, -1, -1))
        frac = _fraction(err, valid, min_valid).reshape(m, a, -1)  # (M, A, Q)
        ja = frac.argmin(dim=1)  # best angle of every translation (small angles win ties)
        pick = _top_candidates(frac.gather(1, ja[:, None]).squeeze(1), grid, candidates)  # (M, K)
        cand, ang = grid[pick], angles[ja.gather(1, pick)]  # (M, K, 2), (M, K)
    else:
        tm, em = _threshold(g_mov, med_mov, exclude)
        err, valid = _errors(ref, (_pack(tm), _pack(em)), grid.unsqueeze(0).expand(m, -1, -1))
        cand = grid[_top_candidates(_fraction(err, valid, min_valid), grid, candidates)]  # (M, K, 2)
        kk = cand.shape[1]
        local = torch.tensor(_LOCAL_TOP, dtype=torch.long, device=dev)  # (L, 2), centre first
        shifts = (cand.unsqueeze(2) + local).reshape(m, 1, -1, 2).expand(m, a, -1, 2).reshape(m * a, -1, 2)
        err, valid = _errors(ref_a, rotated, shifts)
        frac = _fraction(err, valid, min_valid).reshape(m, a, kk, -1).permute(0, 2, 1, 3).reshape(m, kk, -1)
        best = frac.argmin(dim=2)  # (M, K) over (angle, move): small angles, then small moves win ties
        ang = angles[best // local.shape[0]]
        cand = cand + local[best % local.shape[0]]
    # 2. coarse to fine: 9 moves x angles around the estimate, thresholds over the overlap
    for level in range(top, -1, -1):
        g = pyr[level]
        lh, lw = g.shape[-2:]
        centre = _level_centre(h, w, level)
        kk = cand.shape[1]
        base = (cand if level == top else cand * 2).reshape(m * kk, 2)
        delta = _level_step(lh, lw)
        d = torch.full((m * kk,), delta, dtype=torch.float64, device=dev)
        sample = _sample_rows(lh, lw, dev)
        g_ref, in_ref = _partner_view(g, i_ref, prior, level, centre, sample[0])
        g_mov = g.index_select(0, i_mov)
        if kk > 1:
            g_ref, in_ref, g_mov = (t.repeat_interleave(kk, dim=0) for t in (g_ref, in_ref, g_mov))
        s, t, sc, _ = _refine(g_ref, in_ref, g_mov, base, ang.reshape(-1), d, exclude, centre, sample,
                              max_angle)
        cand, ang, score = s.reshape(m, kk, 2), t.reshape(m, kk), sc.reshape(m, kk)
        if kk > 1 and min(lh, lw) >= _PRUNE_SIDE and level > 0:
            i = score.argmin(dim=1)
            cand, ang, score = cand[rows, i, None], ang[rows, i, None], score[rows, i, None]
    delta /= 2.0
    i = score.argmin(dim=1)
    shift, angle, score = cand[rows, i], ang[rows, i], score[rows, i]
    # 3. full-resolution polish: until the angle step is below min_angle_step (halved after a step that stayed)
    rounds = 2 + max(0, math.ceil(math.log2(delta / min_angle_step))) if delta >= min_angle_step else 2
    d = torch.full((m,), delta, dtype=torch.float64, device=dev)
    if kk > 1:  # one row per pair again
        g_ref, in_ref, g_mov = g_ref[::kk], in_ref[::kk], g_mov[::kk]
    for _ in range(rounds):
        shift, angle, score, moved = _refine(g_ref, in_ref, g_mov, shift, angle, d, exclude, centre, sample,
                                             max_angle, _POLISH_OFFSETS)
        d = torch.where(moved, d, d / 2)
    return shift, angle, score


# --------------------------------------------------------------------------------------------------------------
# public API


def _check_args(max_angle, angle_step, min_angle_step, max_bits, exclude_range, max_shift, min_size, candidates,
                pairs, reference) -> None:
    v = check_positive(max_angle, "max_angle", allow_zero=True)
    if v > 45:
        raise ConfigError(f"max_angle: expected degrees in [0, 45] (small rotations), got {max_angle!r}")
    check_positive(angle_step, "angle_step")
    check_positive(min_angle_step, "min_angle_step")
    check_int(max_bits, "max_bits", minimum=1, maximum=16)
    _check_exclude(exclude_range)
    check_int(max_shift, "max_shift", minimum=0)
    check_int(min_size, "min_size", minimum=4)
    check_int(candidates, "candidates", minimum=1, maximum=64)
    check_choice(pairs, "pairs", MTB_PAIRS)
    if reference is not None:
        check_int(reference, "reference")


def mtb_rotation(
    images: torch.Tensor,
    *,
    max_angle: float = 4.0,
    angle_step: float = 1.0,
    min_angle_step: float = 0.02,
    max_bits: int = 6,
    exclude_range: float = 4 / 255,
    max_shift: int = 48,
    min_size: int = 32,
    candidates: int = 4,
    pairs: str = "neighbour",
    reference: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation + translation of every frame to the reference by median threshold bitmaps (Ward 2003, rotation
    search of Grosch 2006 / Jacobs et al. 2008).

    ``(B, N, C, H, W) -> homography (B, N, 3, 3), params (B, N, 3)``: ``params[b, n] = (dx, dy, angle)``
    (pixels, pixels, degrees) with ``aligned(p) = frame_n(R(angle) (p - (dx, dy) - c) + c)``, ``c`` the image
    centre, and ``homography = rotation_homography(params, H, W)``, which maps reference pixel coordinates to
    frame ``n`` (``warp_homography(images, homography)`` realigns the stack; ``align.warp`` with
    ``transform: homography``). With ``angle = 0`` ``(dx, dy)`` is :func:`~torchhdr.align.align_mtb`'s shift.
    The reference frame gets the identity; ``(dx, dy)`` are whole pixels (every frame's own transform to the
    reference is searched, also along a neighbour chain).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] (RGB, grey, or any channel count); or uint8 codes
            ``z = 255 x`` (8-bit frames as read: taken as the float32 frames ``z / 255``, the same result).
        max_angle: largest rotation of a frame to the reference, degrees (in [0, 45]; the whole search stays
            within it, so 0 gives a pure translation).
        angle_step: step of the exhaustive angle grid of the coarsest level, degrees (the refinement steps
            follow the level size: the angle that moves the corners by half a pixel).
        min_angle_step: the full-resolution polish halves its angle step until it is below this, degrees.
        max_bits: number of pyramid levels at most (as :func:`~torchhdr.align.align_mtb`).
        exclude_range: noise band around the median in [0, 1] units (8-bit levels / 255).
        max_shift: largest translation of a pair searched exhaustively at the coarsest level, full-res pixels.
        min_size: the coarsest level keeps at least this many pixels on its short side.
        candidates: coarse hypotheses (translation + angle) refined down the pyramid.
        pairs: ``"neighbour"`` (each frame against its neighbour towards the reference, transforms composed) or
            ``"reference"`` (every frame against the reference).
        reference: reference frame index (negative counts from the end); ``None`` = middle frame ``N // 2``.

    Returns:
        ``(homography, params)`` in the dtype of ``images`` (float32 for half-precision input).

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack. ConfigError: bad arguments.

    References:
        G. Ward, "Fast, Robust Image Registration for Compositing High Dynamic Range Photographs from Hand-Held
        Exposures", Journal of Graphics Tools 8(2), 2003; T. Grosch, "Fast and Robust High Dynamic Range Image
        Generation with Camera and Object Movement", Vision, Modeling and Visualization 2006; K. Jacobs, C. Loscos,
        G. Ward, "Automatic High-Dynamic Range Image Generation for Dynamic Scenes", IEEE CG&A 28(2), 2008.

    Example:
        >>> from torchhdr.testing import synthetic_stack
        >>> s = synthetic_stack(height=96, width=128, frames=3, stops=1.0, shifts=[[3, -2], [0, 0], [-5, 4]])
        >>> hom, params = mtb_rotation(s.images, max_angle=2.0)
        >>> params[0, :, :2].round().tolist(), bool(params[0, :, 2].abs().max() < 0.3)
        ([[3.0, -2.0], [0.0, 0.0], [-5.0, 4.0]], True)
    """
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    check_float(images, "images")
    check_ndim(images, 5, "images", "(B, N, C, H, W)")
    b, n, _, h, w = images.shape
    if n <= 1 or b * h * w == 0:
        check_stack(images)
        grey = None
    else:
        grey = _checked_grey(images, "robust")
    _check_args(max_angle, angle_step, min_angle_step, max_bits, exclude_range, max_shift, min_size, candidates,
                pairs, reference)
    dev = images.device
    dtype = torch.promote_types(images.dtype, torch.float32)  # half precision would round the translations
    ref = _resolve_reference(reference, n)
    others = [i for i in range(n) if i != ref]
    params = torch.zeros(b, n, 3, dtype=torch.float64, device=dev)
    if others and b and h and w:
        partner = {i: ref for i in others} if pairs == "reference" else \
            {i: (i + 1 if i < ref else i - 1) for i in others}
        top = 0
        while top < max_bits - 1 and (min(h, w) >> (top + 1)) >= min_size:
            top += 1
        pyr = _pyramid(grey.reshape(b * n, h, w), top, "robust")
        frame = torch.arange(b, device=dev).mul_(n).unsqueeze(1)
        # rounds: all frames whose partner is solved (one round for "reference": all B (N - 1) pairs at once)
        rounds = [others] if pairs == "reference" else [
            [i for i in others if abs(i - ref) == d] for d in range(1, max(ref, n - 1 - ref) + 1)]
        for group in rounds:
            partners = [partner[i] for i in group]
            i_mov = (frame + torch.tensor(group, device=dev)).reshape(-1)
            i_ref = (frame + torch.tensor(partners, device=dev)).reshape(-1)
            prior = params[:, partners].reshape(-1, 3)  # the partners' transforms to the reference
            shift, angle, _ = _search(pyr, i_ref, i_mov, prior, (h, w), _exclude_levels(exclude_range), max_shift,
                                      float(max_angle), float(angle_step), float(min_angle_step), candidates)
            params[:, group] = torch.cat([shift.double(), angle[:, None]], dim=1).reshape(b, len(group), 3)
    hom = _homography(params[..., 0], params[..., 1], params[..., 2], h, w)
    return hom.to(dtype), params.to(dtype)


def align_mtb_rotation(
    images: torch.Tensor,
    *,
    max_angle: float = 4.0,
    angle_step: float = 1.0,
    min_angle_step: float = 0.02,
    max_bits: int = 6,
    exclude_range: float = 4 / 255,
    max_shift: int = 48,
    min_size: int = 32,
    candidates: int = 4,
    pairs: str = "neighbour",
    reference: int | None = None,
) -> torch.Tensor:
    """Homographies (rotation about the centre + translation) aligning every frame with the reference by MTB.

    ``(B, N, C, H, W) -> (B, N, 3, 3)``; the homography of :func:`mtb_rotation` (see there for the model and the
    arguments), for ``warp_homography`` / ``align.warp`` with ``transform: homography``.

    Example:
        >>> from torchhdr.testing import synthetic_stack
        >>> s = synthetic_stack(height=64, width=96, frames=2, stops=1.0, shifts=[[0, 0], [0, 0]])
        >>> align_mtb_rotation(s.images).shape
        torch.Size([1, 2, 3, 3])
    """
    return mtb_rotation(
        images, max_angle=max_angle, angle_step=angle_step, min_angle_step=min_angle_step, max_bits=max_bits,
        exclude_range=exclude_range, max_shift=max_shift, min_size=min_size, candidates=candidates, pairs=pairs,
        reference=reference,
    )[0]


@register_op(
    "align.mtb_rotation",
    inputs=("images",),
    outputs=("homography",),
    function=align_mtb_rotation,
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class AlignMTBRotation(HDROp):
    """MTB alignment with a small rotation (Ward 2003; Grosch 2006 / Jacobs et al. 2008): homographies to the reference.

    ``(B, N, C, H, W) -> (B, N, 3, 3)``; see :func:`mtb_rotation` for the arguments. Feed the result to
    ``align.warp`` with ``transform: homography``.

    Example:
        >>> op = AlignMTBRotation(max_angle=2.0)
        >>> op(torch.rand(1, 2, 3, 32, 32)).shape
        torch.Size([1, 2, 3, 3])
    """

    def __init__(
        self,
        *,
        max_angle: float = 4.0,
        angle_step: float = 1.0,
        min_angle_step: float = 0.02,
        max_bits: int = 6,
        exclude_range: float = 4 / 255,
        max_shift: int = 48,
        min_size: int = 32,
        candidates: int = 4,
        pairs: str = "neighbour",
        reference: int | None = None,
    ) -> None:
        super().__init__()
        if isinstance(reference, bool) or not (reference is None or isinstance(reference, int)):
            raise ConfigError(f"reference: expected an int frame index or None, got {reference!r}")
        _check_args(max_angle, angle_step, min_angle_step, max_bits, exclude_range, max_shift, min_size, candidates,
                    pairs, reference)
        self._store_config(
            max_angle=float(max_angle), angle_step=float(angle_step), min_angle_step=float(min_angle_step),
            max_bits=max_bits, exclude_range=float(exclude_range), max_shift=max_shift, min_size=min_size,
            candidates=candidates, pairs=pairs, reference=reference,
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return align_mtb_rotation(images, **self.get_config())
