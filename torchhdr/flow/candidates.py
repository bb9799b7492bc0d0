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
and a reduction over the descriptor channels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..align.warp import warp_flow
from .refine import flow_edges

__all__ = ["census_descriptor", "fill_unmatched", "match_cost", "select_flow_candidates"]

_DIRECTIONS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def census_descriptor(image: torch.Tensor, *, radius: int = 2, softness: float = 0.01) -> torch.Tensor:
    """Soft census transform of the channel mean: ``(B, C, H, W) -> (B, (2 radius + 1)^2 - 1, H, W)`` in (0, 1).

    Channel ``k`` is ``sigmoid((I(p + o_k) - I(p)) / softness)`` for the window offsets ``o_k`` (the centre
    excluded; replicated borders). A monotone increasing change of ``I`` leaves the hard census (``softness -> 0``)
    unchanged.

    References:
        R. Zabih and J. Woodfill, "Non-parametric local transforms for computing visual correspondence", ECCV 1994.

    Example:
        >>> x = torch.arange(9.0).reshape(1, 1, 3, 3) / 8
        >>> d = census_descriptor(x, radius=1)
        >>> d.shape, bool(torch.allclose(d, census_descriptor(x.sqrt(), radius=1) , atol=0.3))
        (torch.Size([1, 8, 3, 3]), True)
    """
    g = image.mean(1, keepdim=True)
    r = int(radius)
    h, w = g.shape[-2:]
    p = F.pad(g, (r, r, r, r), mode="replicate")
    bits = []
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dy == 0 and dx == 0:
                continue
            bits.append(torch.sigmoid((p[..., r + dy : r + dy + h, r + dx : r + dx + w] - g) / softness))
    return torch.cat(bits, dim=1)


def _padded_layout(sel: torch.Tensor, b: int) -> tuple[torch.Tensor, int]:
    """Column of each selected pixel (rows of ``sel`` sorted by batch) in a ``(B, M_max)`` layout, and ``M_max``."""
    counts = torch.bincount(sel[:, 0], minlength=b)
    starts = torch.cumsum(counts, 0) - counts
    col = torch.arange(sel.shape[0], device=sel.device) - starts[sel[:, 0]]
    return col, int(counts.max())


def select_flow_candidates(flow: torch.Tensor, source: torch.Tensor, target: torch.Tensor, *,
                           radii: tuple[int, ...] = (2, 4, 8, 16, 32), iterations: int = 2,
                           census_radius: int = 2, softness: float = 0.01, window: int = 17,
                           threshold: float = 2.0, aggregate: int = 3, max_cost: float = 1.0) -> torch.Tensor:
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
        window: odd size of the neighbourhood that decides which pixels are tested.
        threshold: flow difference (pixels) in that neighbourhood above which a pixel is tested.
        aggregate: odd size of the box over which the cost of a candidate field (the flow shifted by the
            candidate offset) is averaged (1 = per pixel).
        max_cost: a pixel changes only when its best cost is at most this (a confident match; in occlusions no
            candidate matches and the pixel keeps its flow); 1 = always.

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
    ct = census_descriptor(target, radius=census_radius, softness=softness)
    cs = census_descriptor(source, radius=census_radius, softness=softness)
    k = ct.shape[1]
    offsets = [(0, 0)] + [(dy * r, dx * r) for r in radii for dy, dx in _DIRECTIONS]
    a = aggregate // 2
    n = b * h * w
    scale = torch.tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)], dtype=flow.dtype, device=flow.device)
    ct_bk = ct.reshape(b, k, h * w)
    base = (torch.arange(b, device=flow.device) * (h * w)).reshape(b, 1)
    out = flow.clone()
    for _ in range(iterations):
        test = flow_edges(out, window, threshold)
        cover = F.max_pool2d(test.to(flow.dtype), aggregate, stride=1, padding=a) > 0 if aggregate > 1 else test
        sel = cover.reshape(b, h, w).nonzero()  # (M, 3), sorted by batch
        if sel.shape[0] == 0:
            break
        # the selected pixels in a dense (B, m) layout; padding slots are flagged by ``real``
        col, m = _padded_layout(sel, b)
        yy0 = torch.zeros(b, m, dtype=torch.long, device=flow.device)
        xx0 = torch.zeros_like(yy0)
        real = torch.zeros(b, m, dtype=torch.bool, device=flow.device)
        yy0[sel[:, 0], col], xx0[sel[:, 0], col], real[sel[:, 0], col] = sel[:, 1], sel[:, 2], True
        lin = base + yy0 * w + xx0  # (B, m); padding slots point at pixel 0 of their image (ignored)
        scatter_at = torch.where(real, lin, torch.full_like(lin, n))  # padding slots write to a dummy element
        desc_t = torch.gather(ct_bk, 2, (yy0 * w + xx0)[:, None].expand(b, k, m))  # (B, K, m)
        flat = out.permute(1, 0, 2, 3).reshape(2, n)
        xf, yf = xx0.to(flow.dtype), yy0.to(flow.dtype)
        if aggregate > 1:
            count = F.avg_pool2d(cover.to(flow.dtype), aggregate, stride=1, padding=a).reshape(n)[lin]
            buf = torch.zeros(n + 1, dtype=flow.dtype, device=flow.device)
        best = bc = None
        for dy, dx in offsets:
            cand = flat[:, base + (yy0 + dy).clamp(0, h - 1) * w + (xx0 + dx).clamp(0, w - 1)]  # (2, B, m)
            px, py = xf + cand[0], yf + cand[1]
            grid = torch.stack([px * scale[0] - 1.0, py * scale[1] - 1.0], dim=-1)[:, None]  # (B, 1, m, 2)
            samp = F.grid_sample(cs, grid, mode="bilinear", padding_mode="border", align_corners=True)[:, :, 0]
            cost = (samp - desc_t).abs().mean(1)  # (B, m)
            inside = (px >= 0) & (px <= w - 1) & (py >= 0) & (py <= h - 1)
            cost = torch.where(inside, cost, torch.ones_like(cost))
            if aggregate > 1:  # mean cost of the candidate field over the aggregate x aggregate window
                buf[scatter_at] = cost
                pooled = F.avg_pool2d(buf[:n].reshape(b, 1, h, w), aggregate, stride=1, padding=a).reshape(n)
                cost = pooled[lin] / count.clamp(min=1e-12)
            if best is None:
                best, bc = cand, cost
            else:
                better = cost < bc
                bc = torch.where(better, cost, bc)
                best = torch.where(better, cand, best)
        keep = real & test.reshape(n)[lin] & (bc <= max_cost)  # only tested pixels with a good match change
        flat = flat.clone()
        flat[:, lin[keep]] = best[:, keep]
        out = flat.reshape(2, b, h, w).permute(1, 0, 2, 3).contiguous()
    return out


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
               softness: float = 0.01, aggregate: int = 5) -> torch.Tensor:
    """Census matching cost of a flow, ``(B, 2, H, W), (B, C, H, W), (B, C, H, W) -> (B, 1, H, W)`` in [0, 1]:
    ``mean_k |D_s(p + w)_k - D_t(p)_k|`` (:func:`census_descriptor`), 1 where ``p + w`` leaves the source,
    box-averaged over ``aggregate x aggregate`` pixels (1 = none)."""
    ct = census_descriptor(target, radius=census_radius, softness=softness)
    ws, inside = warp_flow(census_descriptor(source, radius=census_radius, softness=softness), flow)
    cost = torch.where(inside, (ws - ct).abs().mean(1, keepdim=True), torch.ones_like(ct[:, :1]))
    if aggregate > 1:
        cost = F.avg_pool2d(cost, aggregate, stride=1, padding=aggregate // 2, count_include_pad=False)
    return cost


def fill_unmatched(flow: torch.Tensor, source: torch.Tensor, target: torch.Tensor, *, threshold: float = 0.15,
                   census_radius: int = 2, softness: float = 0.01, aggregate: int = 5, color_box: int = 5,
                   distance_weight: float = 0.002) -> torch.Tensor:
    """Re-fill the flow of pixels without a match (occlusions, gross errors) from their matched surroundings.

    ``(B, 2, H, W), (B, C, H, W), (B, C, H, W) -> (B, 2, H, W)``. Pixels whose :func:`match_cost` exceeds
    ``threshold`` are unmatched (occluded in the source, or wrong). Each takes the flow of one of the nearest
    matched pixels to its left, right, top and bottom: the one whose colour (target, ``color_box`` box mean) is
    closest to the pixel's own colour, plus ``distance_weight`` per pixel of distance. An occluded pixel belongs to
    the surface being covered, which continues it in colour, not to the occluder across the image edge; pixels
    with no matched pixel in any of the four directions keep their flow.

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
                    aggregate=aggregate) <= threshold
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
