"""PatchMatch nearest-neighbour fields (Barnes et al. 2009), vectorised over all pixels.

A nearest-neighbour field (NNF) gives, for every target pixel ``p``, the source pixel ``p + offset(p)`` (and, with
several sources, the source index) whose ``P x P`` patch is most similar to the target patch around ``p``. The
patch distance is the weighted sum of squared differences

    ``D(p, c) = sum_{d in [-r, r]^2} w(p + d) |T(p + d) - S(c + d)|^2``,  ``r = P // 2``, ``c = p + offset(p)``,

summed over the channels. Conventions (DESIGN.md section 2): offsets ``(B, 2, H, W)`` long ``(dx, dy)``, cost
``(B, 1, H, W)``, source index ``(B, 1, H, W)`` long.

Borders: source patches always lie wholly inside the source (matched centres ``c`` keep ``r`` pixels from the
source border), so voting never reads outside it; target patches may stick out of the target, where the missing
target pixels simply carry no weight (their terms are dropped). Source masks (False = invalid, e.g. a hole or a
moving object) are eroded by the patch: a source patch that touches an invalid pixel is never matched.

The algorithm (one iteration): propagation by jump flooding -- every pixel tries the offsets of its neighbours at
distances ``k = 2^L, ..., 2, 1`` along x and y (odd iterations from the left / above, even ones from the right /
below, as in the alternating scan order of the paper), all pixels at once with tensor shifts -- then random search
around the current best match with radii ``R alpha^i`` (``R`` = the source size or the search window,
``alpha = 1/2``) down to one pixel, and, with several sources, one try of a random other source at the same place.
Costs of a candidate field are evaluated with a loop over the ``P^2`` patch offsets of tensor gathers (exact), or on
a ``K``-dimensional PCA projection of the patches (``projection=K``: one gather of ``K`` values per candidate).
Candidates equal to a pixel's current match are not re-evaluated: when few pixels change (propagation in coherent
regions, late iterations) only those are gathered (a ``nonzero`` per candidate field, i.e. one device sync on GPU).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ..core.checks import (
    check_float,
    check_int,
    check_same_device,
    check_tensor,
    check_values,
)
from ..core.errors import ConfigError, DTypeError, ShapeError
from ..core.registry import HDROp, register_op

__all__ = ["PatchMatchSearch", "patch_cost", "patchmatch_search", "pca_patch_basis", "upsample_nnf"]

#: shrink factor of the random-search radius (Barnes et al. 2009)
ALPHA = 0.5


def _work_dtype(dtype: torch.dtype) -> torch.dtype:
    return torch.float64 if dtype == torch.float64 else torch.float32


def _check_patch_size(patch_size: object) -> int:
    p = check_int(patch_size, "patch_size", minimum=1)
    if p % 2 == 0:
        raise ConfigError(f"patch_size: expected an odd int (patch centred on its pixel), got {p}")
    return p


def _check_window(window: object) -> int | None:
    if window is None:
        return None
    return check_int(window, "window", minimum=0)


def _check_projection(projection: object) -> int | None:
    if projection is None:
        return None
    return check_int(projection, "projection", minimum=1)


def _check_args(patch_size: object, iterations: object, window: object, projection: object, jump_flood: object,
                generator: object) -> None:
    _check_patch_size(patch_size)
    check_int(iterations, "iterations", minimum=0)
    _check_window(window)
    _check_projection(projection)
    if not isinstance(jump_flood, bool):
        raise ConfigError(f"jump_flood: expected a bool, got {jump_flood!r}")
    if generator is not None and not isinstance(generator, torch.Generator):
        raise ConfigError(f"generator: expected a torch.Generator or None, got {type(generator).__name__}")


def _as_sources(sources: torch.Tensor, batch: int, channels: int, name: str = "sources") -> tuple[torch.Tensor, bool]:
    """``(B, C, H', W')`` or ``(B, S, C, H', W')`` -> ``(B, S, C, H', W')`` and whether it was multi-source."""
    check_float(sources, name)
    if sources.dim() == 4:
        sources, multi = sources.unsqueeze(1), False
    elif sources.dim() == 5:
        multi = True
    else:
        raise ShapeError(f"{name}: expected (B, C, H', W') or (B, S, C, H', W'), got shape {tuple(sources.shape)}")
    if sources.shape[0] != batch or sources.shape[2] != channels or sources.shape[1] < 1:
        raise ShapeError(
            f"{name}: expected batch {batch}, S >= 1 sources and {channels} channels to match the target, "
            f"got shape {tuple(sources.shape)}"
        )
    return sources, multi


def _check_target(target: torch.Tensor, name: str = "target") -> None:
    check_float(target, name)
    if target.dim() != 4:
        raise ShapeError(f"{name}: expected a 4-D tensor (B, C, H, W), got shape {tuple(target.shape)}")
    check_values(target, name)


class _Problem:
    """Everything the candidate evaluations share: padded target, flat sources, validity of source centres."""

    def __init__(self, target: torch.Tensor, sources: torch.Tensor, weights: torch.Tensor | None,
                 source_mask: torch.Tensor | None, patch_size: int, window: int | None,
                 window_centre: torch.Tensor | None = None) -> None:
        b, c, h, w = target.shape
        s, hs, ws = sources.shape[1], sources.shape[-2], sources.shape[-1]
        r = patch_size // 2
        self.b, self.c, self.h, self.w, self.s, self.hs, self.ws, self.r = b, c, h, w, s, hs, ws, r
        self.window = window
        dev = target.device
        wd = _work_dtype(target.dtype)
        self.dtype = wd
        # target (C, B, H + 2r, W + 2r), zero outside; weights (B, H + 2r, W + 2r), zero outside the target
        self.tpad = F.pad(target.to(wd), (r, r, r, r)).transpose(0, 1).contiguous()
        wt = torch.ones(b, 1, h, w, dtype=wd, device=dev) if weights is None else weights.to(wd).expand(b, 1, h, w)
        self.wpad = F.pad(wt, (r, r, r, r))[:, 0].contiguous()
        # sources (C, B * S * Hs * Ws)
        self.src = sources.to(wd).permute(2, 0, 1, 3, 4).reshape(c, -1).contiguous()
        # allowed centres (B, S, Hs, Ws): whole patch inside the source and on valid (mask True) pixels
        allowed = torch.zeros(b, s, hs, ws, dtype=torch.bool, device=dev)
        allowed[:, :, r : hs - r, r : ws - r] = True
        if source_mask is not None:
            bad = (~source_mask).expand(b, s, 1, hs, ws).reshape(b * s, 1, hs, ws).to(wd)
            bad = F.max_pool2d(bad, patch_size, stride=1, padding=r) > 0
            allowed &= ~bad.reshape(b, s, hs, ws)
        self.allowed = allowed
        self.allowed_flat = allowed.reshape(-1)
        self.py = torch.arange(h, device=dev).view(1, h, 1).expand(b, h, w)
        self.px = torch.arange(w, device=dev).view(1, 1, w).expand(b, h, w)
        self.bidx = torch.arange(b, device=dev).view(b, 1, 1)
        # centre of the search window: the pixel itself, or the pixel moved by the initial offset
        self.centred = window_centre is not None
        if window_centre is None:
            self.wx, self.wy = self.px, self.py
        else:
            self.wx = (self.px + window_centre[:, 0]).clamp(r, ws - 1 - r).contiguous()
            self.wy = (self.py + window_centre[:, 1]).clamp(r, hs - 1 - r).contiguous()
        # clamp ranges of centres: inside the source and within the search window
        self.lo_x = torch.full_like(self.px, r)
        self.hi_x = torch.full_like(self.px, ws - 1 - r)
        self.lo_y = torch.full_like(self.py, r)
        self.hi_y = torch.full_like(self.py, hs - 1 - r)
        if window is not None:
            self.lo_x = torch.maximum(self.lo_x, self.wx - window)
            self.hi_x = torch.minimum(self.hi_x, self.wx + window)
            self.lo_y = torch.maximum(self.lo_y, self.wy - window)
            self.hi_y = torch.minimum(self.hi_y, self.wy + window)
        self.desc_t: torch.Tensor | None = None
        self.desc_s: torch.Tensor | None = None
        self.wmean: torch.Tensor | None = None

    def clamp(self, cx: torch.Tensor, cy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Into the search window, then into the source (where the window misses the source, e.g. a target
        larger than the source, the centre stays in the source and :meth:`valid` rejects it)."""
        r = self.r
        cx = torch.maximum(torch.minimum(cx, self.hi_x), self.lo_x).clamp_(r, self.ws - 1 - r)
        cy = torch.maximum(torch.minimum(cy, self.hi_y), self.lo_y).clamp_(r, self.hs - 1 - r)
        return cx, cy

    def flat(self, cx: torch.Tensor, cy: torch.Tensor, cs: torch.Tensor) -> torch.Tensor:
        return (((self.bidx * self.s + cs) * self.hs + cy) * self.ws + cx).reshape(-1)

    def valid(self, cx: torch.Tensor, cy: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        ok = self.allowed_flat[idx].view(self.b, self.h, self.w)
        if self.window is not None:
            ok = ok & ((cx - self.wx).abs() <= self.window) & ((cy - self.wy).abs() <= self.window)
        return ok

    def exact_cost(self, cx: torch.Tensor, cy: torch.Tensor, cs: torch.Tensor) -> torch.Tensor:
        """Weighted SSD ``(B, H, W)`` of the centres (already clamped into the source); inf where not allowed."""
        idx = self.flat(cx, cy, cs)
        r, h, w = self.r, self.h, self.w
        acc = torch.zeros(self.b, h, w, dtype=self.dtype, device=self.src.device)
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                vals = self.src.index_select(1, idx + (dy * self.ws + dx)).view(self.c, self.b, h, w)
                vals = vals.sub_(self.tpad[:, :, r + dy : r + dy + h, r + dx : r + dx + w]).square_()
                d2 = vals.sum(0) if self.c > 1 else vals[0]
                acc.addcmul_(d2, self.wpad[:, r + dy : r + dy + h, r + dx : r + dx + w])
        return torch.where(self.valid(cx, cy, idx), acc, torch.full_like(acc, math.inf))

    def cost(self, cx: torch.Tensor, cy: torch.Tensor, cs: torch.Tensor) -> torch.Tensor:
        if self.desc_s is None:
            return self.exact_cost(cx, cy, cs)
        idx = self.flat(cx, cy, cs)
        k = self.desc_s.shape[0]
        d = self.desc_s.index_select(1, idx).view(k, self.b, self.h, self.w).sub_(self.desc_t).square_().sum(0)
        d = d * self.wmean
        return torch.where(self.valid(cx, cy, idx), d, torch.full_like(d, math.inf))

    def cost_at(self, fx: torch.Tensor, fy: torch.Tensor, fs: torch.Tensor, sel: torch.Tensor) -> torch.Tensor:
        """Costs ``(M,)`` of candidate centres for the target pixels ``sel`` (flat ``(B H W)`` indices) only."""
        h, w, r = self.h, self.w, self.r
        bb = sel // (h * w)
        yy = (sel // w) % h
        xx = sel % w
        idx = ((bb * self.s + fs) * self.hs + fy) * self.ws + fx
        ok = self.allowed_flat[idx]
        if self.window is not None:
            if self.centred:
                wx, wy = self.wx.reshape(-1).index_select(0, sel), self.wy.reshape(-1).index_select(0, sel)
            else:
                wx, wy = xx, yy
            ok = ok & ((fx - wx).abs() <= self.window) & ((fy - wy).abs() <= self.window)
        if self.desc_s is not None:
            k = self.desc_s.shape[0]
            d = (self.desc_s.index_select(1, idx) - self.desc_t.view(k, -1).index_select(1, sel)).square_().sum(0)
            d = d * self.wmean.reshape(-1).index_select(0, sel)
        else:
            wp = w + 2 * r
            tidx = (bb * (h + 2 * r) + yy + r) * wp + xx + r
            tflat = self.tpad.view(self.c, -1)
            wflat = self.wpad.view(-1)
            d = torch.zeros(sel.shape[0], dtype=self.dtype, device=sel.device)
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    ti = tidx + (dy * wp + dx)
                    vals = self.src.index_select(1, idx + (dy * self.ws + dx)).sub_(tflat.index_select(1, ti)).square_()
                    d.addcmul_(vals.sum(0) if self.c > 1 else vals[0], wflat.index_select(0, ti))
        return torch.where(ok, d, torch.full_like(d, math.inf))

    def set_projection(self, target: torch.Tensor, sources: torch.Tensor, dims: int, generator: torch.Generator) -> None:
        p = 2 * self.r + 1
        basis = pca_patch_basis(target, sources, patch_size=p, dims=dims, generator=generator).to(self.dtype)
        kernel = basis.reshape(-1, self.c, p, p)  # (K, C, P, P)
        r = self.r
        t = F.pad(target.to(self.dtype), (r, r, r, r), mode="replicate")
        self.desc_t = F.conv2d(t, kernel).transpose(0, 1).contiguous()  # (K, B, H, W)
        src = sources.to(self.dtype).flatten(0, 1)
        ds = F.conv2d(F.pad(src, (r, r, r, r)), kernel)  # (B S, K, Hs, Ws); only allowed centres are used
        self.desc_s = ds.reshape(self.b, self.s, -1, self.hs, self.ws).permute(2, 0, 1, 3, 4).reshape(ds.shape[1], -1).contiguous()
        self.wmean = F.avg_pool2d(self.wpad.unsqueeze(1), p, stride=1)[:, 0] * (p * p)


def pca_patch_basis(target: torch.Tensor, sources: torch.Tensor, *, patch_size: int = 7, dims: int = 8,
                    samples: int = 4096, generator: torch.Generator | None = None) -> torch.Tensor:
    """Principal directions of ``P x P`` patches (target and sources pooled) for a low-dimensional patch distance.

    ``(B, C, H, W), (B, [S,] C, H', W') -> (K, C P^2)`` orthonormal rows (``K = min(dims, C P^2)``), the top
    eigenvectors of the covariance of ``samples`` random patches from each image. Projected distances
    ``||U (x - y)||^2 <= ||x - y||^2`` approximate the SSD (exact when ``K = C P^2``).

    Args:
        target: ``(B, C, H, W)`` float.
        sources: ``(B, C, H', W')`` or ``(B, S, C, H', W')`` float.
        patch_size: odd patch side ``P``.
        dims: number of components ``K`` (>= 1).
        samples: patches drawn per image.
        generator: CPU generator for the patch positions (None: a fixed seed 0).

    Returns:
        basis ``(K, C P^2)`` float64 (layout ``(C, P, P)`` flattened, as ``conv2d`` kernels).

    Example:
        >>> u = pca_patch_basis(torch.rand(1, 3, 16, 16), torch.rand(1, 3, 16, 16), patch_size=3, dims=4)
        >>> u.shape, torch.allclose(u @ u.T, torch.eye(4, dtype=u.dtype), atol=1e-8)
        (torch.Size([4, 27]), True)
    """
    p = _check_patch_size(patch_size)
    dims = check_int(dims, "dims", minimum=1)
    samples = check_int(samples, "samples", minimum=1)
    _check_target(target)
    src, _ = _as_sources(sources, target.shape[0], target.shape[1])
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    c = target.shape[1]
    rows = []
    for img in [target] + [src[:, i] for i in range(src.shape[1])]:
        h, w = img.shape[-2:]
        if h < p or w < p:
            raise ShapeError(f"images must be at least {p} x {p} for patch_size {p}, got {h} x {w}")
        m = min(samples, (h - p + 1) * (w - p + 1))
        ys = torch.randint(0, h - p + 1, (m,), generator=gen, device=gen.device).to(img.device)
        xs = torch.randint(0, w - p + 1, (m,), generator=gen, device=gen.device).to(img.device)
        ar = torch.arange(p, device=img.device)
        iy, ix = (ys[:, None] + ar)[:, :, None], (xs[:, None] + ar)[:, None, :]  # (m, P, 1), (m, 1, P)
        patches = img[:, :, iy, ix].to(torch.float64)  # (B, C, m, P, P): only the sampled patches, never unfold
        rows.append(patches.permute(0, 2, 1, 3, 4).reshape(-1, c * p * p))
    x = torch.cat(rows)
    x = x - x.mean(0, keepdim=True)
    cov = x.T @ x / max(x.shape[0] - 1, 1)
    _, vecs = torch.linalg.eigh(cov)
    k = min(dims, c * p * p)
    return vecs[:, -k:].flip(1).T.contiguous()


def upsample_nnf(offsets: torch.Tensor, index: torch.Tensor | None = None, *, size: tuple[int, int],
                 ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Nearest-neighbour upsampling of an NNF to ``size`` with offsets scaled by the size ratio (coarse-to-fine).

    ``(B, 2, h, w)[, (B, 1, h, w)] -> (B, 2, H, W)[, (B, 1, H, W)]``; pixel ``p`` takes the offset of coarse pixel
    ``floor(p h / H)`` times ``H / h`` (per axis), rounded.

    Example:
        >>> off = torch.ones(1, 2, 2, 2, dtype=torch.long)
        >>> upsample_nnf(off, size=(4, 4))[0].unique().tolist()
        [2]
    """
    check_tensor(offsets, "offsets")
    if offsets.dim() != 4 or offsets.shape[1] != 2 or offsets.dtype != torch.long:
        raise ShapeError(f"offsets: expected a (B, 2, h, w) long tensor, got {tuple(offsets.shape)} {offsets.dtype}")
    h0, w0 = offsets.shape[-2:]
    h, w = size
    dev = offsets.device
    iy = (torch.arange(h, device=dev) * h0) // h
    ix = (torch.arange(w, device=dev) * w0) // w
    off = offsets[:, :, iy][:, :, :, ix]
    scale = torch.tensor([w / w0, h / h0], dtype=torch.float64, device=dev).view(1, 2, 1, 1)
    off = torch.round(off.to(torch.float64) * scale).to(torch.long)
    idx = None if index is None else index[:, :, iy][:, :, :, ix]
    return off, idx


def patch_cost(target: torch.Tensor, sources: torch.Tensor, offsets: torch.Tensor, index: torch.Tensor | None = None,
               weights: torch.Tensor | None = None, *, patch_size: int = 7) -> torch.Tensor:
    """Exact patch distance of a given NNF: ``D(p) = sum_d w(p + d) |T(p + d) - S(p + offset(p) + d)|^2``.

    ``(B, C, H, W), (B, [S,] C, H', W'), (B, 2, H, W)[, (B, 1, H, W)] -> (B, 1, H, W)`` for any offsets: terms
    whose target pixel ``p + d`` lies outside the target or whose source pixel lies outside the source are dropped
    (for the NNFs of :func:`patchmatch_search`, whose source patches lie inside, this is the search's cost).

    Example:
        >>> x = torch.rand(1, 3, 12, 12)
        >>> float(patch_cost(x, x, torch.zeros(1, 2, 12, 12, dtype=torch.long), patch_size=3)[0, 0, 5, 5])
        0.0
    """
    p = _check_patch_size(patch_size)
    _check_target(target)
    b, c, h, w = target.shape
    src, _ = _as_sources(sources, b, c)
    _check_nnf(offsets, index, b, h, w, src.shape[1])
    prob = _Problem(target, src, _check_weights(weights, b, h, w), None, p, None)
    cx, cy = prob.px + offsets[:, 0], prob.py + offsets[:, 1]
    cs = torch.zeros_like(cx) if index is None else index[:, 0]
    r, hs, ws = prob.r, prob.hs, prob.ws
    acc = torch.zeros(b, h, w, dtype=prob.dtype, device=target.device)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            qx, qy = cx + dx, cy + dy
            ok = (qx >= 0) & (qx < ws) & (qy >= 0) & (qy < hs)
            idx = prob.flat(qx.clamp(0, ws - 1), qy.clamp(0, hs - 1), cs)
            vals = prob.src.index_select(1, idx).view(c, b, h, w)
            d2 = vals.sub_(prob.tpad[:, :, r + dy : r + dy + h, r + dx : r + dx + w]).square_().sum(0)
            acc.addcmul_(d2, prob.wpad[:, r + dy : r + dy + h, r + dx : r + dx + w] * ok)
    return acc.unsqueeze(1).to(target.dtype)


def _check_weights(weights: torch.Tensor | None, b: int, h: int, w: int) -> torch.Tensor | None:
    if weights is None:
        return None
    check_float(weights, "weights")
    if weights.dim() != 4 or weights.shape[0] not in (1, b) or weights.shape[1] != 1 or tuple(weights.shape[2:]) != (h, w):
        raise ShapeError(f"weights: expected (B, 1, H, W) = ({b}, 1, {h}, {w}), got {tuple(weights.shape)}")
    check_values(weights, "weights", 0.0)
    return weights


def _check_nnf(offsets: torch.Tensor, index: torch.Tensor | None, b: int, h: int, w: int, s: int,
               name: str = "offsets") -> None:
    check_tensor(offsets, name)
    if offsets.dtype != torch.long:
        raise DTypeError(f"{name}: expected a long (int64) tensor of (dx, dy) pixel offsets, got {offsets.dtype}")
    if tuple(offsets.shape) != (b, 2, h, w):
        raise ShapeError(f"{name}: expected (B, 2, H, W) = ({b}, 2, {h}, {w}), got {tuple(offsets.shape)}")
    if index is not None:
        check_tensor(index, "index")
        if index.dtype != torch.long:
            raise DTypeError(f"index: expected a long (int64) tensor of source indices, got {index.dtype}")
        if tuple(index.shape) != (b, 1, h, w):
            raise ShapeError(f"index: expected (B, 1, H, W) = ({b}, 1, {h}, {w}), got {tuple(index.shape)}")
        if index.numel() and (int(index.min()) < 0 or int(index.max()) >= s):
            raise ShapeError(f"index: expected source indices in [0, {s - 1}], got [{int(index.min())}, {int(index.max())}]")


def _randint(low: torch.Tensor | int, high: torch.Tensor | int, shape: tuple[int, ...], gen: torch.Generator,
             device: torch.device) -> torch.Tensor:
    """Uniform integers in ``[low, high]`` (inclusive, broadcast tensors allowed) from ``gen``."""
    u = torch.rand(shape, generator=gen, device=gen.device, dtype=torch.float64).to(device)
    span = (torch.as_tensor(high, device=device) - torch.as_tensor(low, device=device) + 1).clamp(min=1)
    return torch.as_tensor(low, device=device) + torch.minimum((u * span).to(torch.long), span - 1)


def _jumps(h: int, w: int, jump_flood: bool) -> list[int]:
    if not jump_flood:
        return [1]
    top = 1
    while top * 2 < max(h, w):
        top *= 2
    out = []
    while top >= 1:
        out.append(top)
        top //= 2
    return out


def patchmatch_search(
    target: torch.Tensor,
    sources: torch.Tensor,
    init: torch.Tensor | None = None,
    init_index: torch.Tensor | None = None,
    weights: torch.Tensor | None = None,
    source_mask: torch.Tensor | None = None,
    *,
    patch_size: int = 7,
    iterations: int = 5,
    window: int | None = None,
    window_from_init: bool = False,
    projection: int | None = None,
    jump_flood: bool = True,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, ...]:
    """PatchMatch nearest-neighbour field from a target to one or several sources (Barnes et al. 2009).

    ``(B, C, H, W), (B, C, H', W') -> offsets (B, 2, H, W) long, cost (B, 1, H, W)``; with a stack of sources
    ``(B, S, C, H', W')`` also ``index (B, 1, H, W)`` long. Target pixel ``p`` matches pixel ``p + offset(p)`` of
    source ``index(p)``; ``cost`` is the exact weighted SSD of the two ``P x P`` patches (summed over channels;
    ``inf`` where no allowed match was found, e.g. a search window that only sees masked source). See the module
    docstring for borders, masks and the iteration.

    Args:
        target: ``(B, C, H, W)`` float, finite.
        sources: ``(B, C, H', W')`` or ``(B, S, C, H', W')`` float, same ``B`` and ``C``; ``H', W' >= P``.
        init: optional starting offsets ``(B, 2, h, w)`` long (e.g. the NNF of a coarser scale: upsampled with
            offsets scaled by ``H / h`` when the size differs); clamped into the allowed range. None: random
            centres, uniform over the allowed source centres (or the search window).
        init_index: optional ``(B, 1, h, w)`` long source indices of ``init`` (multi-source).
        weights: optional ``(B, 1, H, W)`` >= 0 per-pixel target weights inside the patch sum (0 = ignore, e.g. a
            hole to fill).
        source_mask: optional bool ``(B, 1, H', W')`` or ``(B, S, 1, H', W')``, True = usable. Source patches that
            touch a False pixel are never matched.
        patch_size: odd patch side ``P`` (default 7).
        iterations: PatchMatch iterations (propagation + random search); 0 returns the initialisation.
        window: optional search window: ``|dx|, |dy| <= window`` for every match.
        window_from_init: measure the window around the initial offsets ``init`` (``|dx - init_dx| <= window``):
            a search that only refines a given field (e.g. one upsampled from a coarser scale) and cannot jump
            away from it. Without ``init`` the window stays around zero.
        projection: optional ``K``: search on a ``K``-dim PCA projection of the patches (:func:`pca_patch_basis`;
            target borders replicate-padded, weights as the patch mean weight); the returned cost is exact.
        jump_flood: propagate at distances ``2^L, ..., 1`` per iteration (True) or from the direct neighbours only.
        generator: ``torch.Generator`` for the random init and search (None: a fresh one seeded 0, so results are
            reproducible); samples are drawn on its device.

    Returns:
        ``(offsets, cost)``, or ``(offsets, cost, index)`` for 5-D ``sources``. Cost in the target's dtype.

    Raises:
        DTypeError / ShapeError: bad tensors (non-float images, mismatched shapes, sources smaller than a patch,
            non-long offsets, non-bool masks).
        ValueRangeError: non-finite images, negative weights.
        DeviceError: tensors on different devices.
        ConfigError: bad parameters.

    References:
        C. Barnes, E. Shechtman, A. Finkelstein and D. B. Goldman, "PatchMatch: a randomized correspondence
        algorithm for structural image editing", ACM TOG 28(3), 2009; seed 002 section 3.4.3.2 (Sen et al. 2012).

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> src = torch.rand(1, 1, 32, 32, generator=g)
        >>> tgt = src[:, :, 2:30, 3:31]  # tgt(p) = src(p + (3, 2))
        >>> off, cost = patchmatch_search(tgt, src, patch_size=5, iterations=4, generator=g)
        >>> bool((off[0, :, 4:-4, 4:-4] == torch.tensor([3, 2]).view(2, 1, 1)).all())
        True
    """
    p = _check_patch_size(patch_size)
    iterations = check_int(iterations, "iterations", minimum=0)
    window = _check_window(window)
    projection = _check_projection(projection)
    _check_args(p, iterations, window, projection, jump_flood, generator)
    if not isinstance(window_from_init, bool):
        raise ConfigError(f"window_from_init: expected a bool, got {window_from_init!r}")
    _check_target(target)
    b, c, h, w = target.shape
    src, multi = _as_sources(sources, b, c)
    check_same_device("target", target, "sources", src)
    check_values(src, "sources")
    n_src, hs, ws = src.shape[1], src.shape[-2], src.shape[-1]
    if hs < p or ws < p:
        raise ShapeError(f"sources: expected H', W' >= patch_size {p}, got {hs} x {ws}")
    weights = _check_weights(weights, b, h, w)
    if weights is not None:
        check_same_device("target", target, "weights", weights)
    if source_mask is not None:
        check_tensor(source_mask, "source_mask")
        if source_mask.dtype != torch.bool:
            raise DTypeError(f"source_mask: expected a bool tensor (True = usable), got dtype {source_mask.dtype}")
        want = (b, n_src, 1, hs, ws) if multi else (b, 1, hs, ws)
        if source_mask.dim() != len(want) or source_mask.shape[0] not in (1, b) or tuple(source_mask.shape[1:]) != want[1:]:
            raise ShapeError(f"source_mask: expected {want}, got {tuple(source_mask.shape)}")
        check_same_device("target", target, "source_mask", source_mask)
        if not multi:
            source_mask = source_mask.unsqueeze(1)
    gen = generator if generator is not None else torch.Generator(device=target.device).manual_seed(0)
    dev = target.device
    if b == 0 or h == 0 or w == 0:
        off = torch.zeros(b, 2, h, w, dtype=torch.long, device=dev)
        cost = torch.zeros(b, 1, h, w, dtype=target.dtype, device=dev)
        return (off, cost, torch.zeros(b, 1, h, w, dtype=torch.long, device=dev)) if multi else (off, cost)

    shape = (b, h, w)
    # ---- initialisation
    centre = None
    if init is not None:
        check_tensor(init, "init")
        if init.dtype != torch.long:
            raise DTypeError(f"init: expected long (int64) (dx, dy) offsets, got dtype {init.dtype}")
        if init.dim() != 4 or init.shape[0] != b or init.shape[1] != 2:
            raise ShapeError(f"init: expected (B, 2, h, w) = ({b}, 2, h, w) offsets, got {tuple(init.shape)}")
        check_same_device("target", target, "init", init)
        if init_index is not None:
            check_tensor(init_index, "init_index")
            if init_index.dtype != torch.long:
                raise DTypeError(f"init_index: expected long (int64) source indices, got dtype {init_index.dtype}")
            if tuple(init_index.shape) != (b, 1) + tuple(init.shape[-2:]):
                raise ShapeError(f"init_index: expected (B, 1, h, w) matching init, got {tuple(init_index.shape)}")
        if tuple(init.shape[-2:]) != (h, w):
            init, init_index = upsample_nnf(init, init_index, size=(h, w))
        centre = init if (window_from_init and window is not None) else None
    prob = _Problem(target, src, weights, source_mask, p, window, centre)
    if projection is not None:
        prob.set_projection(target, src, projection, gen)
    if init is not None:
        cx, cy = prob.clamp(prob.px + init[:, 0], prob.py + init[:, 1])
        cs = torch.zeros(shape, dtype=torch.long, device=dev) if init_index is None else init_index[:, 0].clamp(0, n_src - 1)
    elif window is None and source_mask is not None:
        # uniform over the allowed centres of all sources
        wts = prob.allowed.reshape(b, -1).to(torch.float64)
        wts = torch.where(wts.sum(1, keepdim=True) > 0, wts, torch.ones_like(wts))
        pick = torch.multinomial(wts.to(gen.device), h * w, replacement=True, generator=gen).to(dev).view(shape)
        cx, cy, cs = pick % ws, (pick // ws) % hs, pick // (ws * hs)
    else:
        cx, cy = prob.clamp(_randint(prob.lo_x, prob.hi_x, shape, gen, dev), _randint(prob.lo_y, prob.hi_y, shape, gen, dev))
        cs = _randint(0, n_src - 1, shape, gen, dev)
    cost = prob.cost(cx, cy, cs)

    n_pix = b * h * w

    def consider(nx: torch.Tensor, ny: torch.Tensor, ns: torch.Tensor) -> None:
        """Keep the candidate where it is cheaper. Only the pixels whose candidate differs from their current
        match are evaluated when they are few (propagation in coherent regions)."""
        nonlocal cx, cy, cs, cost
        nx, ny = prob.clamp(nx, ny)
        changed = (nx != cx) | (ny != cy) | (ns != cs)
        sel = changed.view(-1).nonzero().squeeze(1)
        m = sel.shape[0]
        if m == 0:
            return
        if m > n_pix // 3:
            nc = prob.cost(nx, ny, ns)
            better = nc < cost
            cx, cy, cs = torch.where(better, nx, cx), torch.where(better, ny, cy), torch.where(better, ns, cs)
            cost = torch.where(better, nc, cost)
            return
        fx, fy, fs = nx.reshape(-1)[sel], ny.reshape(-1)[sel], ns.reshape(-1)[sel]
        nc = prob.cost_at(fx, fy, fs, sel)
        better = nc < cost.reshape(-1)[sel]
        put = sel[better]
        # cx, cy, cs, cost are always fresh tensors owned here (results of where / clamp / randint): update in place
        cx.view(-1)[put] = fx[better]
        cy.view(-1)[put] = fy[better]
        cs.view(-1)[put] = fs[better]
        cost.view(-1)[put] = nc[better]

    jumps = _jumps(h, w, jump_flood)
    radius0 = max(hs, ws) if window is None else max(min(max(hs, ws), 2 * window), 1)
    radii = []
    rad = float(radius0)
    while rad >= 1:
        radii.append(int(rad))
        rad *= ALPHA
    for it in range(iterations):
        # jump flooding: the long jumps matter while good offsets are rare (early iterations), so the largest
        # step shrinks by 4x per iteration. One iteration = two half passes (as two scans of the paper): propagation
        # from the left / above, random search; propagation from the right / below, random search.
        steps = [k for k in jumps if k <= max(jumps[0] >> (2 * it), 1)]
        for forward in (True, False):
            for k in steps:
                for axis in (2, 1):  # x (W) then y (H)
                    n = w if axis == 2 else h
                    if k >= n:
                        continue
                    # neighbour q = p - k e (forward) or p + k e: candidate centre c(q) + (p - q)
                    sl_dst = [slice(None)] * 3
                    sl_src = [slice(None)] * 3
                    if forward:
                        sl_dst[axis], sl_src[axis] = slice(k, None), slice(None, n - k)
                    else:
                        sl_dst[axis], sl_src[axis] = slice(None, n - k), slice(k, None)
                    step = k if forward else -k
                    nx, ny, ns = cx.clone(), cy.clone(), cs.clone()
                    nx[tuple(sl_dst)] = cx[tuple(sl_src)] + (step if axis == 2 else 0)
                    ny[tuple(sl_dst)] = cy[tuple(sl_src)] + (step if axis == 1 else 0)
                    ns[tuple(sl_dst)] = cs[tuple(sl_src)]
                    consider(nx, ny, ns)
            for rad in radii:
                # uniform over the part of the square [c - R, c + R]^2 that is allowed (not clamped onto its edge)
                nx = _randint(torch.maximum(cx - rad, prob.lo_x), torch.minimum(cx + rad, prob.hi_x), shape, gen, dev)
                ny = _randint(torch.maximum(cy - rad, prob.lo_y), torch.minimum(cy + rad, prob.hi_y), shape, gen, dev)
                consider(nx, ny, cs)
            if n_src > 1:
                consider(cx, cy, (cs + _randint(1, n_src - 1, shape, gen, dev)) % n_src)

    if projection is not None:
        cost = prob.exact_cost(cx, cy, cs)
    offsets = torch.stack([cx - prob.px, cy - prob.py], dim=1)
    cost = cost.unsqueeze(1).to(target.dtype)
    if multi:
        return offsets, cost, cs.unsqueeze(1)
    return offsets, cost


@register_op(
    "patchmatch.search",
    inputs=("ldr", "images"),
    outputs=("nnf", "nnf_cost", "nnf_index"),
    function=patchmatch_search,
    optional_inputs=("mask",),
    differentiable=False,
    compilable=False,
    deterministic=True,
)
class PatchMatchSearch(HDROp):
    """PatchMatch nearest-neighbour field from a target image to a stack of sources (Barnes et al. 2009).

    ``(B, C, H, W), (B, S, C, H', W')[, mask (B, S, 1, H', W')] -> offsets (B, 2, H, W), cost (B, 1, H, W),
    index (B, 1, H, W)`` (4-D sources give index 0); see :func:`patchmatch_search` for the arguments.

    Example:
        >>> op = PatchMatchSearch(patch_size=3, iterations=2)
        >>> off, cost, idx = op(torch.rand(1, 3, 16, 16), torch.rand(1, 2, 3, 16, 16))
        >>> off.shape, cost.shape, idx.shape
        (torch.Size([1, 2, 16, 16]), torch.Size([1, 1, 16, 16]), torch.Size([1, 1, 16, 16]))
    """

    def __init__(self, *, patch_size: int = 7, iterations: int = 5, window: int | None = None,
                 window_from_init: bool = False, projection: int | None = None, jump_flood: bool = True,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        _check_args(patch_size, iterations, window, projection, jump_flood, generator)
        if not isinstance(window_from_init, bool):
            raise ConfigError(f"window_from_init: expected a bool, got {window_from_init!r}")
        self._store_config(patch_size=patch_size, iterations=iterations, window=window,
                           window_from_init=window_from_init, projection=projection, jump_flood=jump_flood,
                           generator=generator)

    def forward(self, target: torch.Tensor, sources: torch.Tensor,
                mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = patchmatch_search(target, sources, source_mask=mask, **self.get_config())
        if len(out) == 2:
            off, cost = out
            return off, cost, torch.zeros_like(cost, dtype=torch.long)
        return out  # type: ignore[return-value]
