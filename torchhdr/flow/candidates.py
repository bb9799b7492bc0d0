"""Discrete candidate selection for variational flow: census matching of propagated flows (PatchMatch-style).

Coarse-to-fine variational flow blurs motion boundaries: the flow of a foreground object bleeds into the background
over a band as wide as the smoothing of the coarse levels (tens of pixels for large displacements), and thin
structures are lost. A continuous solver cannot jump out of such a band, but a discrete test can: every pixel near a
flow discontinuity tries the flows of pixels at distances ``r`` in eight directions (the propagation step of
PatchMatch, Barnes et al. 2009, and of PatchMatch stereo / flow fusion, Bleyer et al. 2011, Lempitsky et al. 2010)
and keeps the one whose match is best, so the correct flow of a surface spreads across the band from the inside.

The matching cost is the mean absolute difference of soft census descriptors (Zabih & Woodfill 1994: the signs of
``I(q) - I(p)`` over a ``(2 R + 1)^2`` window, here smoothed by a sigmoid of width ``softness`` so that bilinear
sampling of the source descriptor is meaningful); census depends only on the intensity ORDER in the window, so the
cost is invariant to any monotone change of exposure or response, as the gradient-constancy data term of the
variational solver.

Pixels that no candidate matches (mostly occlusions: their surface is hidden in the source) are re-filled by
:func:`fill_unmatched` from the nearest matched pixels in the four axis directions, taking the one most similar in
colour (the covered surface continues the occluded pixel's colour; the occluder lies across an image edge).

Everything is vectorised: the selected pixels (whose window holds flows differing by more than a threshold) are
gathered once per iteration, and each candidate is a gather of the flow, a bilinear gather of the source descriptor
(``grid_sample``; a few candidates per call, bounded by ``chunk_elements``), a reduction over the descriptor
channels and a separable box sum of the costs at the tested pixels. The sparse census (``census_step=2``: the 8
pixels at distance 2) costs a third of the full 5 x 5 one and is what ``flow.gradient_constancy`` uses.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..align.warp import warp_flow
from .refine import flow_edges

__all__ = ["census_descriptor", "fill_unmatched", "match_cost", "select_flow_candidates"]

_DIRECTIONS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def census_descriptor(image: torch.Tensor, *, radius: int = 2, softness: float = 0.01, step: int = 1) -> torch.Tensor:
    """Soft census transform of the channel mean: ``(B, C, H, W) -> (B, K, H, W)`` in (0, 1).

    Channel ``k`` is ``sigmoid((I(p + o_k) - I(p)) / softness)`` for the window offsets ``o_k``: the offsets of
    the ``(2 radius + 1)^2`` window whose coordinates are multiples of ``step`` (``step = 1``: all of them,
    ``K = (2 radius + 1)^2 - 1``; ``step = radius``: the sparse census of the 8 pixels at distance ``radius``),
    the centre excluded; replicated borders. A monotone increasing change of ``I`` leaves the hard census
    (``softness -> 0``) unchanged.

    References:
        R. Zabih and J. Woodfill, "Non-parametric local transforms for computing visual correspondence", ECCV 1994;
        sparse census patterns: W. S. Fife and J. K. Archibald, "Improved census transforms for resource-optimized
        stereo vision", IEEE TCSVT 23, 2013.

    Example:
        >>> x = torch.arange(9.0).reshape(1, 1, 3, 3) / 8
        >>> d = census_descriptor(x, radius=1)
        >>> d.shape, bool(torch.allclose(d, census_descriptor(x.sqrt(), radius=1) , atol=0.3))
        (torch.Size([1, 8, 3, 3]), True)
        >>> census_descriptor(x, radius=2, step=2).shape
        torch.Size([1, 8, 3, 3])
    """
    g = image.mean(1, keepdim=True)
    r, s = int(radius), int(step)
    h, w = g.shape[-2:]
    p = F.pad(g, (r, r, r, r), mode="replicate")
    offsets = [(dy, dx) for dy in range(-r, r + 1) for dx in range(-r, r + 1)
               if not ((dy == 0 and dx == 0) or dy % s or dx % s)]
    out = g.new_empty(g.shape[0], len(offsets), h, w)
    for i, (dy, dx) in enumerate(offsets):  # written in place (no concatenation of the channels)
        o = out[:, i : i + 1]
        torch.sub(p[..., r + dy : r + dy + h, r + dx : r + dx + w], g, out=o)
        o.div_(softness).sigmoid_()
    return out


def _padded_layout(sel: torch.Tensor, b: int) -> tuple[torch.Tensor, int]:
    """Column of each selected pixel (rows of ``sel`` sorted by batch) in a ``(B, M_max)`` layout, and ``M_max``."""
    counts = torch.bincount(sel[:, 0], minlength=b)
    starts = torch.cumsum(counts, 0) - counts
    col = torch.arange(sel.shape[0], device=sel.device) - starts[sel[:, 0]]
    return col, int(counts.max())


def _box_sum(x: torch.Tensor, size: int) -> torch.Tensor:
    """Sum of ``x (..., H, W)`` over the ``size x size`` box around each pixel (zeros outside), separably."""
    a = size // 2
    if a == 0:
        return x
    h, w = x.shape[-2:]
    p = F.pad(x, (a, a, a, a))
    rows = p[..., 0:w]
    for i in range(1, size):
        rows = rows + p[..., i : i + w]
    out = rows[..., 0:h, :]
    for i in range(1, size):
        out = out + rows[..., i : i + h, :]
    return out


def _box_sums_at(values: torch.Tensor, pixels: torch.Tensor, at: torch.Tensor, shape: tuple[int, int, int], a: int,
                 buf: torch.Tensor) -> torch.Tensor:
    """``(G, S) -> (G, T)``: values stored at the flat indices ``pixels`` of the zero-padded (by ``a``) image
    ``buf (G, B (H + 2a) (W + 2a) + 1)`` (zero wherever no value is ever stored; the last element is discarded),
    summed over the ``(2a + 1)^2`` box around the flat unpadded pixels ``at``."""
    b, h, w = shape
    buf.index_copy_(1, pixels, values)
    p = buf[:, :-1].reshape(-1, b, h + 2 * a, w + 2 * a)
    if a == 0:
        return p.reshape(-1, b * h * w).index_select(1, at)
    rows = p[..., 0:w] + p[..., 1 : 1 + w]  # in place from here: fresh large tensors cost page faults
    for i in range(2, 2 * a + 1):
        rows.add_(p[..., i : i + w])
    sums = rows[..., 0:h, :] + rows[..., 1 : 1 + h, :]
    for i in range(2, 2 * a + 1):
        sums.add_(rows[..., i : i + h, :])
    return sums.reshape(-1, b * h * w).index_select(1, at)


def _box_mean_at(values: torch.Tensor, pixels: torch.Tensor, at: torch.Tensor, shape: tuple[int, int, int],
                 size: int) -> torch.Tensor:
    """Box means of sparse values at some pixels: ``values (G, S)`` stored at the flat pixel indices ``pixels (S,)``
    of a ``shape = (B, H, W)`` image (index ``B H W`` = discarded, e.g. padding slots), zero elsewhere; returns
    ``(G, T)``: the sum over the ``size x size`` box around each flat pixel of ``at (T,)``, divided by the number of
    box pixels inside the image. Equals ``avg_pool2d(..., count_include_pad=False)`` of the scattered image at
    those pixels (to float rounding); where every in-image box pixel holds a value, it is their mean. (The
    selection uses the sums: all candidates of a pixel share its count.)"""
    b, h, w = shape
    a = size // 2
    hp, wp = h + 2 * a, w + 2 * a
    yx = pixels % (h * w)
    padded = torch.where(pixels < b * h * w, (pixels // (h * w)) * (hp * wp) + (yx // w + a) * wp + yx % w + a,
                         b * hp * wp)
    buf = values.new_zeros(values.shape[0], b * hp * wp + 1)
    count = _box_sum(torch.ones(1, h, w, dtype=values.dtype, device=values.device), size).reshape(h * w)
    return _box_sums_at(values, padded, at, shape, a, buf) / count.index_select(0, at % (h * w))


def select_flow_candidates(flow: torch.Tensor, source: torch.Tensor, target: torch.Tensor, *,
                           radii: tuple[int, ...] = (2, 4, 8, 16, 32), iterations: int = 2,
                           census_radius: int = 2, softness: float = 0.01, window: int = 17,
                           threshold: float = 2.0, aggregate: int = 3, max_cost: float = 1.0,
                           census_step: int = 1, chunk_elements: int = 1 << 21) -> torch.Tensor:
    """Replace the flow of pixels near flow discontinuities by the best-matching flow of their surroundings.

    ``(B, 2, H, W), (B, C, H, W), (B, C, H, W) -> (B, 2, H, W)``. In each iteration every pixel whose
    ``window x window`` neighbourhood holds flows differing by more than ``threshold`` pixels tries its own flow
    and the flows of the pixels at distance ``r`` (each of ``radii``) in the 8 axis and diagonal directions, and
    takes the one with the lowest census cost ``mean_k |D_s(p + w)_k - D_t(p)_k|`` (:func:`census_descriptor`;
    a candidate mapping outside the source costs 1). Ties keep the current flow.

    Args:
        flow: backward flow ``(B, 2, H, W)`` with ``target(p) ~ source(p + flow(p))``.
        source, target: frames ``(B, C, H, W)`` (any monotone exposure difference).
        radii: candidate distances in pixels.
        iterations: propagation rounds (each sees the result of the previous one).
        census_radius: census window radius.
        softness: sigmoid width of the soft census (intensity units).
        census_step: spacing of the census offsets (:func:`census_descriptor` ``step``; 2 with radius 2: the
            8-pixel sparse census, a third of the work of the full one).
        window: odd size of the neighbourhood that decides which pixels are tested.
        threshold: flow difference (pixels) in that neighbourhood above which a pixel is tested.
        aggregate: odd size of the box over which the cost of a candidate field (the flow shifted by the
            candidate offset) is averaged (1 = per pixel).
        max_cost: a pixel changes only when its best cost is at most this (a confident match; in occlusions no
            candidate matches and the pixel keeps its flow); 1 = always.
        chunk_elements: memory bound: candidates are sampled together in groups of about this many descriptor
            values (the result does not depend on it).

    Returns:
        the new flow ``(B, 2, H, W)``.

    References:
        C. Barnes, E. Shechtman, A. Finkelstein and D. B. Goldman, "PatchMatch", SIGGRAPH 2009 (propagation);
        M. Bleyer, C. Rhemann and C. Rother, "PatchMatch stereo", BMVC 2011; R. Zabih and J. Woodfill, ECCV 1994.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> src = torch.rand(1, 1, 24, 40, generator=g)
        >>> tgt = torch.roll(src, 3, dims=-1)  # target(x) = source(x - 3): true flow u = -3
        >>> flow = torch.full((1, 2, 24, 40), 0.0); flow[:, 0] = -3.0; flow[:, 0, :, 15:25] = 0.0  # a wrong band
        >>> out = select_flow_candidates(flow, src, tgt, radii=(4, 8), threshold=1.0)
        >>> bool((out[0, 0, 2:-2, 5:] + 3.0).abs().max() < 1e-6)
        True
    """
    b, _, h, w = flow.shape
    dev, dt = flow.device, flow.dtype
    hw = h * w
    n = b * hw
    ct = census_descriptor(target, radius=census_radius, softness=softness, step=census_step)
    cs = census_descriptor(source, radius=census_radius, softness=softness, step=census_step)
    k = ct.shape[1]
    ct_bk = ct.reshape(b, k, hw)
    offsets = [(0, 0)] + [(dy * r, dx * r) for r in radii for dy, dx in _DIRECTIONS]
    ody = torch.tensor([o[0] for o in offsets], device=dev)
    odx = torch.tensor([o[1] for o in offsets], device=dev)
    scale = torch.tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)], dtype=dt, device=dev)
    count = _box_sum(torch.ones(1, h, w, dtype=dt, device=dev), aggregate).reshape(hw)  # in-image box pixels
    uv = flow.permute(0, 2, 3, 1).contiguous().reshape(n, 2)  # rows (u, v) of the flat pixels (a copy)
    for _ in range(iterations):
        test = flow_edges(uv.reshape(b, h, w, 2).permute(0, 3, 1, 2), window, threshold)
        cover = _box_sum(test.to(dt), aggregate) > 0  # the tested pixels and their aggregate boxes
        sel = cover.reshape(b, h, w).nonzero()  # (M, 3), sorted by batch
        if sel.shape[0] == 0:
            break
        at = test.reshape(n).nonzero()[:, 0]  # the tested pixels (all are cover pixels), flat
        best_sum, best_idx = _best_candidates(uv, cs, ct_bk, offsets, sel, at, (b, h, w), scale, aggregate,
                                              chunk_elements)
        keep = best_sum / count[at % hw] <= max_cost  # only tested pixels with a good match change
        tb, trem = at // hw, at % hw
        ty, tx = trem // w, trem % w
        src = tb * hw + (ty + ody[best_idx]).clamp(0, h - 1) * w + (tx + odx[best_idx]).clamp(0, w - 1)
        new = uv[src]
        uv = uv.clone()
        uv[at[keep]] = new[keep]
    return uv.reshape(b, h, w, 2).permute(0, 3, 1, 2).contiguous()


def _best_candidates(uv: torch.Tensor, cs: torch.Tensor, ct_bk: torch.Tensor, offsets: list[tuple[int, int]],
                 sel: torch.Tensor, at: torch.Tensor, shape: tuple[int, int, int], scale: torch.Tensor,
                 aggregate: int, chunk_elements: int) -> tuple[torch.Tensor, ...]:
    """Summed box cost of the best candidate at the tested pixels ``at`` and its index (``(T,)`` each), evaluated on
    the cover pixels ``sel`` only (gathered into a dense ``(B, m)`` layout of slots)."""
    b, h, w = shape
    hw = h * w
    dev, dt = uv.device, uv.dtype
    k = ct_bk.shape[1]
    a = aggregate // 2
    hp, wp = h + 2 * a, w + 2 * a  # the zero-padded image of the box sums
    low, high = torch.zeros(2, dtype=dt, device=dev), torch.tensor([w - 1, h - 1], dtype=dt, device=dev)
    shifts_y, shifts_x = sorted({o[0] for o in offsets}), sorted({o[1] for o in offsets})
    iy_list, ix_list = [shifts_y.index(o[0]) for o in offsets], [shifts_x.index(o[1]) for o in offsets]
    iy, ix = torch.tensor(iy_list, device=dev), torch.tensor(ix_list, device=dev)
    # the cover pixels (the tested ones and their aggregate boxes) in a dense (B, m) layout of "slots"
    col, m = _padded_layout(sel, b)
    yy = torch.zeros(b, m, dtype=torch.long, device=dev)
    xx = torch.zeros_like(yy)
    yy[sel[:, 0], col], xx[sel[:, 0], col] = sel[:, 1], sel[:, 2]  # padding slots: pixel 0 (ignored)
    real = torch.zeros(b, m, dtype=torch.bool, device=dev)
    real[sel[:, 0], col] = True
    bidx = torch.arange(b, device=dev).reshape(b, 1)
    # where each slot's cost goes in the padded box-sum image (padding slots: a discarded last element)
    pix = torch.where(real, bidx * (hp * wp) + (yy + a) * wp + xx + a, b * hp * wp).reshape(b * m)
    desc_t = torch.gather(ct_bk, 2, (yy * w + xx)[:, None].expand(b, k, m)).unsqueeze(2)  # (B, K, 1, m)
    xy = torch.stack([xx, yy], dim=-1).to(dt).unsqueeze(1)  # (B, 1, m, 2)
    # flat row start and column of every distinct candidate shift (replicated borders), (B, shifts, m)
    rows = torch.stack([bidx * hw + (yy + d).clamp(0, h - 1) * w for d in shifts_y], dim=1)
    cols = torch.stack([(xx + d).clamp(0, w - 1) for d in shifts_x], dim=1)
    group = max(1, int(chunk_elements) // max(b * m * k, 1))
    buf = torch.zeros(min(group, len(offsets)), b * hp * wp + 1, dtype=dt, device=dev)
    # the flow rows as single elements of twice the width (a 1-D gather of 8 or 16 bytes is ~2x faster than one of
    # 2-element rows)
    uv_rows = uv.view(torch.float64 if dt == torch.float32 else torch.complex128).reshape(-1) \
        if dt in (torch.float32, torch.float64) and uv.is_contiguous() else None
    best_sum = best_idx = None
    o0 = 0
    while o0 < len(offsets):
        o1 = 1 if o0 == 0 else min(len(offsets), o0 + group)
        c = o1 - o0
        if c == 1:
            src = rows[:, iy_list[o0] : iy_list[o0] + 1] + cols[:, ix_list[o0] : ix_list[o0] + 1]  # (B, 1, m)
        else:
            src = rows.index_select(1, iy[o0:o1]) + cols.index_select(1, ix[o0:o1])  # (B, c, m)
        # (B, c, m, 2): where each candidate maps the slot's pixel in the source
        if uv_rows is not None:
            pxy = uv_rows.index_select(0, src.reshape(-1)).view(dt).reshape(b, c, m, 2).add_(xy)
        else:
            pxy = uv.index_select(0, src.reshape(-1)).reshape(b, c, m, 2).add_(xy)
        # outside the source: a coordinate changed by the clamp (the 2 flags of a position read as one int16)
        outside = torch.ne(torch.clamp(pxy, low, high), pxy).view(torch.int16).squeeze(-1) != 0
        # zero padding reads outside the image only taps of weight 0 (a position on the last row or column) or of
        # positions outside the source (cost 1 below): the costs of border padding, at less work
        # (grid_sample beats a manual bilinear gather of a channels-last descriptor, 4 rows of K = 8 and a blend,
        # by 2x on 1 MP, and a table of the 4 taps per pixel by 3.5x)
        samp = F.grid_sample(cs, pxy.mul_(scale).sub_(1.0), mode="bilinear", padding_mode="zeros",
                             align_corners=True)
        cost = samp.sub_(desc_t).abs_().mean(1)  # (B, c, m)
        cost.masked_fill_(outside, 1.0)
        # summed cost of the candidate field over the aggregate box of each tested pixel (one count for all
        # candidates of a pixel: the sums rank them as the means do)
        sums = _box_sums_at(cost.transpose(0, 1).reshape(c, b * m), pix, at, (b, h, w), a, buf[:c])
        for j in range(c):  # strictly better only: ties keep the earlier candidate (the current flow)
            if best_sum is None:
                best_sum, best_idx = sums[0].clone(), torch.zeros_like(at)
                continue
            better = sums[j] < best_sum
            torch.minimum(best_sum, sums[j], out=best_sum)
            best_idx.masked_fill_(better, o0 + j)
        o0 = o1
    return best_sum, best_idx


def _nearest_index(ok: torch.Tensor, dim: int, reverse: bool) -> torch.Tensor:
    """Index along ``dim`` of the nearest True of ``ok`` before (or, ``reverse``, after) each position; -1 if none."""
    n = ok.shape[dim]
    shape = [1] * ok.dim()
    shape[dim] = n
    ar = torch.arange(n, device=ok.device).reshape(shape).expand_as(ok)
    none = torch.full_like(ar, -1)
    if not reverse:
        return torch.where(ok, ar, none).cummax(dim).values
    idx = torch.where(ok.flip(dim), ar, none).cummax(dim).values
    return torch.where(idx >= 0, n - 1 - idx, none).flip(dim)


def match_cost(flow: torch.Tensor, source: torch.Tensor, target: torch.Tensor, *, census_radius: int = 2,
               softness: float = 0.01, aggregate: int = 5, census_step: int = 1) -> torch.Tensor:
    """Census matching cost of a flow, ``(B, 2, H, W), (B, C, H, W), (B, C, H, W) -> (B, 1, H, W)`` in [0, 1]:
    ``mean_k |D_s(p + w)_k - D_t(p)_k|`` (:func:`census_descriptor`), 1 where ``p + w`` leaves the source,
    box-averaged over ``aggregate x aggregate`` pixels (1 = none); ``census_step``: :func:`census_descriptor`."""
    ct = census_descriptor(target, radius=census_radius, softness=softness, step=census_step)
    ws, inside = warp_flow(census_descriptor(source, radius=census_radius, softness=softness, step=census_step),
                           flow)
    cost = torch.where(inside, (ws - ct).abs().mean(1, keepdim=True), torch.ones_like(ct[:, :1]))
    if aggregate > 1:
        cost = F.avg_pool2d(cost, aggregate, stride=1, padding=aggregate // 2, count_include_pad=False)
    return cost


def fill_unmatched(flow: torch.Tensor, source: torch.Tensor, target: torch.Tensor, *, threshold: float = 0.15,
                   census_radius: int = 2, softness: float = 0.01, aggregate: int = 5, color_box: int = 5,
                   distance_weight: float = 0.002, census_step: int = 1) -> torch.Tensor:
    """Re-fill the flow of pixels without a match (occlusions, gross errors) from their matched surroundings.

    ``(B, 2, H, W), (B, C, H, W), (B, C, H, W) -> (B, 2, H, W)``. Pixels whose :func:`match_cost` exceeds
    ``threshold`` are unmatched (occluded in the source, or wrong). Each takes the flow of one of the nearest
    matched pixels to its left, right, top and bottom: the one whose colour (target, ``color_box`` box mean) is
    closest to the pixel's own colour, plus ``distance_weight`` per pixel of distance. An occluded pixel belongs to
    the surface being covered, which continues it in colour, not to the occluder across the image edge; pixels
    with no matched pixel in any of the four directions keep their flow. ``census_radius``, ``softness``,
    ``aggregate`` and ``census_step`` are those of :func:`match_cost`.

    References:
        the left-right-check fill of stereo matching (e.g. D. Scharstein and R. Szeliski, IJCV 47, 2002), here
        with a colour criterion instead of the stereo "smaller disparity" rule so that it holds for any flow.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> src = torch.rand(1, 1, 16, 32, generator=g)
        >>> tgt = torch.roll(src, 2, dims=-1)
        >>> flow = torch.zeros(1, 2, 16, 32); flow[:, 0] = -2.0; flow[:, 0, :, 10:14] = 7.0  # a wrong band
        >>> out = fill_unmatched(flow, src, tgt)
        >>> bool((out[0, 0, :, 8:16] + 2.0).abs().max() < 1e-6)
        True
    """
    b, _, h, w = flow.shape
    ok = match_cost(flow, source, target, census_radius=census_radius, softness=softness,
                    aggregate=aggregate, census_step=census_step) <= threshold
    if bool(ok.all()):
        return flow.clone()
    g = target.to(flow.dtype)
    gm = F.avg_pool2d(g, color_box, stride=1, padding=color_box // 2, count_include_pad=False) if color_box > 1 else g
    best_flow = flow.clone()
    best = torch.full_like(flow[:, :1], float("inf"))
    c = g.shape[1]
    for dim in (3, 2):
        n = flow.shape[dim]
        pos = torch.arange(n, device=flow.device).reshape([n if i == dim else 1 for i in range(4)])
        for reverse in (False, True):
            idx = _nearest_index(ok, dim, reverse)
            has = idx >= 0
            i = idx.clamp(min=0)
            cf = torch.gather(flow, dim, i.expand(b, 2, h, w))
            col = torch.gather(gm, dim, i.expand(b, c, h, w))
            score = (col - g).abs().mean(1, keepdim=True) + distance_weight * (pos - i).abs().to(flow.dtype)
            score = torch.where(has, score, torch.full_like(score, float("inf")))
            better = score < best
            best = torch.where(better, score, best)
            best_flow = torch.where(better, cf, best_flow)
    return torch.where(ok, flow, best_flow)
