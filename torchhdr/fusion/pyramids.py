"""Gaussian and Laplacian image pyramids (Burt & Adelson 1983) with OpenCV's sizes and borders, and pyramid blending.

Reduce (:func:`pyr_down`): blur with the separable 5-tap binomial kernel ``[1, 4, 6, 4, 1] / 16`` under reflect-101
borders (OpenCV's ``BORDER_DEFAULT``: ``x[-1] = x[1]``), keep the even samples; a side of ``n`` pixels becomes
``(n + 1) // 2``, so every size works (odd sizes keep their last sample). Expand (:func:`pyr_up`): insert zeros
between the samples, blur with ``4 x`` the same kernel under reflect-101 borders of the zero-inserted signal, crop to
the requested size (``2 n - 1`` or ``2 n``) -- written in its polyphase form (even outputs ``(x[i-1] + 6 x[i] +
x[i+1]) / 8``, odd outputs ``(x[i] + x[i+1]) / 2``, ``x[-1] = x[1]``, ``x[n] = x[n-1]``), which is what
``cv2.pyrDown`` / ``cv2.pyrUp`` compute. Laplacian levels are ``G_l - expand(G_{l+1})`` and the coarsest level is
the Gaussian residual, so :func:`laplacian_collapse` reconstructs the input exactly (up to rounding) for any size.

:func:`laplacian_blend` blends N images with N weight maps level by level (Burt & Adelson 1983, Mertens et al. 2007).
Without autograd it runs from coarse to fine: every frame and weight map is reduced once, the coarser levels are
blended (recursively) into one collapsed image, and each finer level is then written in ONE pass over its rows,
chunk by chunk in reused cache-sized buffers, adding every frame's Laplacian term while the chunk is in cache (no
Laplacian level or blended pyramid is ever stored whole). With autograd it works on whole levels, out of place.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import torch

from ..core.checks import (
    check_float,
    check_int,
    check_ndim,
    check_same_device,
    check_stack,
    check_values,
)
from ..core.errors import ConfigError, ShapeError

__all__ = [
    "default_levels",
    "gaussian_pyramid",
    "laplacian_blend",
    "laplacian_collapse",
    "laplacian_pyramid",
    "pyr_down",
    "pyr_up",
]


def _work(dtype: torch.dtype) -> torch.dtype:
    return torch.float64 if dtype == torch.float64 else torch.float32


def _check_image4(x: object, name: str) -> torch.Tensor:
    check_float(x, name)
    check_ndim(x, 4, name, "(B, C, H, W)")
    if x.shape[-1] < 1 or x.shape[-2] < 1:
        raise ShapeError(f"{name}: expected H, W >= 1, got shape {tuple(x.shape)}")
    return x


class _Workspace:
    """Reusable scratch buffers, one flat storage per name viewed to each requested shape.

    Large CPU allocations are expensive (fresh pages fault in one by one: an elementwise op into a new 9 MB tensor
    measured 4x slower than into a reused one), so the blend reuses its buffers across levels and frames. A name
    requested at a larger size than before gets a new buffer (views handed out earlier keep the old one). ``plans``
    caches the views a chunked kernel derives from its buffers, per shape (each view costs a Python-level op; a
    level's chunks mostly share one shape)."""

    def __init__(self, device: torch.device, dtype: torch.dtype) -> None:
        self.device, self.dtype = device, dtype
        self._bufs: dict[str, torch.Tensor] = {}
        self.plans: dict[tuple, tuple] = {}

    def get(self, name: str, shape: Sequence[int]) -> torch.Tensor:
        numel = math.prod(shape)
        buf = self._bufs.get(name)
        if buf is None or buf.numel() < numel:
            buf = torch.empty(numel, dtype=self.dtype, device=self.device)
            self._bufs[name] = buf
        return buf[:numel].view(*shape)


@functools.lru_cache(maxsize=256)
def _cpu_scalar(value: float, dtype: torch.dtype) -> torch.Tensor:
    return torch.tensor(value, dtype=dtype)


def _sc(value: float, like: torch.Tensor, dtype: torch.dtype | None = None) -> torch.Tensor | float:
    """``value`` for an op on ``like``: on CPU a cached 0-dim tensor of ``dtype`` (default ``like``'s):
    ``x.mul_(t)`` with it is the same product as ``x.mul_(value)`` without the per-call conversion of a Python
    scalar (measured ~1.3 us of a 2 us call; the fast paths make hundreds of these calls per image); elsewhere the
    Python number itself."""
    if like.device.type != "cpu":
        return value
    return _cpu_scalar(value, like.dtype if dtype is None else dtype)


def _sc_t(value: float, like: torch.Tensor) -> torch.Tensor:
    """``value`` as a 0-dim tensor of ``like``'s dtype and device, for arguments that must be tensors (e.g. the
    ``input`` of ``addcmul``): cached on CPU (see :func:`_sc`), a fresh one elsewhere."""
    if like.device.type == "cpu":
        return _cpu_scalar(value, like.dtype)
    return torch.full((), value, dtype=like.dtype, device=like.device)


def _buffer(ws: _Workspace | None, name: str, shape: Sequence[int], like: torch.Tensor) -> torch.Tensor:
    return like.new_empty(shape) if ws is None else ws.get(name, shape)


def _sum5(o: torch.Tensor, t: Sequence[torch.Tensor], fast: bool) -> torch.Tensor:
    """``o = t0 + 4 t1 + 6 t2 + 4 t3 + t4`` (into ``o``; autograd-safe when not ``fast``)."""
    if fast:
        torch.add(t[0], t[4], out=o)
    else:
        o.copy_(t[0] + t[4])
    return o.add_(t[2], alpha=6.0).add_(t[1], alpha=4.0).add_(t[3], alpha=4.0)


def _reflect_list(n: int, idx: Sequence[int]) -> list[int]:
    if n == 1:
        return [0] * len(idx)
    period = 2 * (n - 1)
    out = []
    for i in idx:
        i %= period
        out.append(period - i if i >= n else i)
    return out


_TAPS = (1.0, 4.0, 6.0, 4.0, 1.0)


#: elements per chunk of rows in the workspace (no-autograd) path, per CPU thread (see :func:`_chunk_scale`): the
#: chunk's temporaries stay in each core's cache (measured ~2x faster elementwise ops than on whole 1024x768 RGB
#: levels). On a 2-core Xeon with 2 MB of L2 per core, fuse_mertens 1024x768: 2^18 per thread 2-12% faster than
#: 2^17 in 11 of 11 interleaved same-process comparisons (float32 and uint8 frames, 1 and 2 threads; 2026-12-13;
#: 2^19 no better). The weight pass keeps its own chunk (``mertens._CHUNK_PIXELS``)
_CHUNK_ELEMS = 1 << 18


def _chunk_scale(device: torch.device) -> int:
    """How many times the per-thread chunk sizes a chunk holds: on CPU the intra-op threads (each op splits its
    chunk between them, so each thread's share stays the size that fits its core's cache; measured at 2 threads:
    fuse_mertens 1024x768 ~25% faster than with one thread's chunk); elsewhere 16 (a GPU wants large launches;
    chunks only bound the temporaries there)."""
    return max(1, torch.get_num_threads()) if device.type == "cpu" else 16


def _down_rows(x: torch.Tensor, c0: int, c1: int, v: torch.Tensor, out: torch.Tensor, fast: bool) -> None:
    """Output rows ``[c0, c1)`` of pyr_down(x) (unscaled, x 256) into ``out`` (.., c1 - c0, mw); ``v`` is a
    (.., c1 - c0, >= w + 4) scratch for the vertical pass."""
    _vertical5(x, c0, c1, v[..., 2 : x.shape[-1] + 2], fast)
    _pad_columns(v, x.shape[-1])
    _sum5(out, [v[..., k : k + 2 * out.shape[-1] - 1 : 2] for k in range(5)], fast)


def _vertical5(x: torch.Tensor, c0: int, c1: int, vc: torch.Tensor, fast: bool) -> None:
    """The vertical 5-tap pass of pyr_down rows ``[c0, c1)`` (unscaled) into ``vc`` (.., c1 - c0, w)."""
    h = x.shape[-2]
    i0, i1 = max(c0, 1), min(c1, (h - 3) // 2 + 1)  # rows whose 5 taps lie inside the image
    if i1 > i0:
        dst = vc if (i0, i1) == (c0, c1) else vc[..., i0 - c0 : i1 - c0, :]
        _sum5(dst, [x[..., 2 * i0 + k - 2 : 2 * i1 + k - 3 : 2, :] for k in range(5)], fast)
    else:
        i0 = i1 = c0
    border = [i for i in range(c0, c1) if not i0 <= i < i1]
    if border:
        idx = [j for i in border for j in _reflect_list(h, range(2 * i - 2, 2 * i + 3))]
        rows = x.index_select(-2, torch.tensor(idx, device=x.device)).unflatten(-2, (len(border), 5))
        taps = torch.tensor(_TAPS, dtype=x.dtype, device=x.device).view(5, 1)
        edge = (rows * taps).sum(dim=-2)  # (.., len(border), w)
        before = [j for j, i in enumerate(border) if i < i0]
        if before:
            vc[..., 0 : len(before), :] = edge[..., 0 : len(before), :]
        if len(border) > len(before):
            vc[..., i1 - c0 : c1 - c0, :] = edge[..., len(before) :, :]


def _pad_columns(v: torch.Tensor, w: int) -> None:
    """Reflect-101 columns ``v[..., 0:2]`` and ``v[..., w + 2 : w + 4]`` from ``v[..., 2 : w + 2]``."""
    for j, col in zip((0, 1, w + 2, w + 3), _reflect_list(w, [-2, -1, w, w + 1])):  # slices, not index lists
        v[..., j : j + 1] = v[..., col + 2 : col + 3]


def _down_rows_ws(x: torch.Tensor, c0: int, c1: int, out: torch.Tensor, ws: _Workspace) -> None:
    """:func:`_down_rows` in workspace buffers (views cached per shape in ``ws.plans``), scaled: rows ``[c0, c1)``
    of pyr_down(x) itself into ``out``. The horizontal pass runs on contiguous planes:
    ``out_j = E_j + 4 O_j + 6 E_{j+1} + 4 O_{j+1} + E_{j+2}`` with ``E_i = v[2 i] / 256``,
    ``O_i = v[2 i + 1] / 256``, the padded rows read as complex pairs and split (and scaled: a power of two, so
    exactly the unscaled sum times 1/256) by two strided ``mul`` (instead of strided operands in every op)."""
    *lead, _, w = x.shape
    mw, m = out.shape[-1], c1 - c0
    key = ("down", tuple(lead), m, w)
    plan = ws.plans.get(key)
    if plan is None:
        wv = w + 4 + (w % 2)  # even: pairs of columns viewed as complex numbers
        v = ws.get("v", (*lead, m, wv))
        cols = _reflect_list(w, [-2, -1, w, w + 1])
        pads = tuple((v[..., j : j + 1], v[..., c + 2 : c + 3]) for j, c in zip((0, 1, w + 2, w + 3), cols))
        vz = torch.view_as_complex(v.unflatten(-1, (wv // 2, 2)))
        ev, od = ws.get("de", (*lead, m, mw + 2)), ws.get("do", (*lead, m, mw + 1))
        plan = (
            v[..., 2 : w + 2], pads, vz.real[..., : mw + 2], vz.imag[..., : mw + 1], ev, od,
            ws.get("dt", (*lead, m, mw)), od[..., :mw], od[..., 1:], ev[..., :mw], ev[..., 2:], ev[..., 1 : mw + 1],
        )
        ws.plans[key] = plan
    vc, pads, re, im, ev, od, t, o0, o1, e0, e2, e1 = plan
    _vertical5(x, c0, c1, vc, True)
    for dst, src in pads:
        dst.copy_(src)
    scale = _sc(1.0 / 256.0, ev)
    torch.mul(re, scale, out=ev)
    torch.mul(im, scale, out=od)
    torch.add(o0, o1, out=t)
    torch.add(e0, e2, out=out).add_(e1, alpha=6.0).add_(t, alpha=4.0)


def _down(
    x: torch.Tensor, ws: _Workspace | None = None, name: str = "d", out: torch.Tensor | None = None
) -> torch.Tensor:
    """pyr_down without checks; ``x`` (..., H, W). With a workspace: no allocation, chunks of rows (each scaled
    while in cache), result in ``out`` or else buffer ``name`` (valid until the next call with that name); without:
    fresh tensors, autograd-safe."""
    *lead, h, w = x.shape
    mh, mw = (h + 1) // 2, (w + 1) // 2
    if out is None:
        out = _buffer(ws, name, (*lead, mh, mw), x)
    if ws is None:
        _down_rows(x, 0, mh, x.new_empty(*lead, mh, w + 4), out, False)
        return out.mul_(1.0 / 256.0)
    step = max(1, _CHUNK_ELEMS * _chunk_scale(x.device) // max(1, math.prod(lead) * (w + 5)))
    for c0 in range(0, mh, step):
        c1 = min(mh, c0 + step)
        oc = out[..., c0:c1, :]
        _down_rows_ws(x, c0, c1, oc, ws)
    return out


def _up_step(x: torch.Tensor) -> int:
    """Input rows per chunk of :func:`_up_rows` (the chunk's temporaries stay in cache)."""
    *lead, _, w = x.shape
    return max(1, _CHUNK_ELEMS * _chunk_scale(x.device) // max(1, math.prod(lead) * 4 * (w + 1)))


def _up_rows_h(x: torch.Tensor, a: int, b: int, size: Sequence[int], ws: _Workspace, name: str = "u"):
    """The horizontal pass of ``pyr_up(x, size) x 64`` for input rows ``[a, b)`` (plus one neighbour each side):
    ``(up, mid, down, r)``, three (.., b - a, W) views of workspace buffer ``name + "h"`` (valid until the next call
    with ``name``) with which output row ``2 (a + i)`` is ``up_i + 6 mid_i + down_i`` and row ``2 (a + i) + 1`` is
    ``4 (mid_i + down_i)``, and ``r = min(2b, H) - 2a`` the number of output rows. The even / odd output columns
    are computed as contiguous planes and interleaved in one vectorised pass (``torch.complex``)."""
    *lead, h, w = x.shape
    th, tw = size
    n, r = b - a, min(2 * b, th) - 2 * a
    key = ("uph", name, tuple(lead), n, w, tw)
    plan = ws.plans.get(key)
    if plan is None:
        xp = ws.get(name + "p", (*lead, n + 2, w + 2))
        q = 2 if w > 1 else 1
        hx = ws.get(name + "h", (*lead, n + 2, w, 2))
        even, odd = ws.get(name + "e", (*lead, n + 2, w)), ws.get(name + "o", (*lead, n + 2, w))
        hv = hx.view(*lead, n + 2, 2 * w)[..., :tw]
        plan = (
            xp[..., :, 1 : w + 1], xp[..., 1 : n + 1, 1 : w + 1], xp[..., 0:1, 1 : w + 1], xp[..., n + 1 :, 1 : w + 1],
            xp[..., :, 0:1], xp[..., :, q : q + 1], xp[..., :, w + 1 :], xp[..., :, w : w + 1],
            xp[..., :, :-2], xp[..., :, 1:-1], xp[..., :, 2:], even, odd, torch.view_as_complex(hx),
            hv[..., :-2, :], hv[..., 1:-1, :], hv[..., 2:, :],
        )
        ws.plans[key] = plan
    rows, inner, top_row, bot_row, pl, pl_src, pr, pr_src, le, mm, ri, even, odd, hz, up, mid, down = plan
    if a >= 1 and b <= h - 1:
        rows.copy_(x[..., a - 1 : b + 1, :])
    else:
        inner.copy_(x[..., a:b, :])
        top = a - 1 if a >= 1 else (1 if h > 1 else 0)  # x[-1] = x[1]
        bot = min(b, h - 1)  # x[h] = x[h-1]
        top_row.copy_(x[..., top : top + 1, :])
        bot_row.copy_(x[..., bot : bot + 1, :])
    pl.copy_(pl_src)
    pr.copy_(pr_src)
    torch.add(le, ri, out=even).add_(mm, alpha=6.0)
    torch.add(mm, ri, out=odd).mul_(_sc(4.0, odd))
    torch.complex(even, odd, out=hz)  # interleave: one vectorised pass
    return up, mid, down, r


def _up_rows(x: torch.Tensor, a: int, b: int, size: Sequence[int], ws: _Workspace, name: str = "u") -> torch.Tensor:
    """Rows ``[2a, min(2b, H))`` of ``pyr_up(x, size) x 64`` (unscaled) from input rows ``[a, b)`` (plus one
    neighbour each side): a view of workspace buffer ``name + "x"``, valid until the next call with ``name``
    (:func:`_up_rows_h`, then the vertical pass writes whole rows)."""
    up, mid, down, r = _up_rows_h(x, a, b, size, ws, name)
    *lead, n, tw = up.shape
    out = ws.get(name + "x", (*lead, n, 2, tw))
    torch.add(up, down, out=out[..., 0, :]).add_(mid, alpha=6.0)
    oo = out[..., 1, :]
    torch.add(mid, down, out=oo).mul_(_sc(4.0, oo))
    return out.view(*lead, 2 * n, tw)[..., :r, :]


def _up_add(acc: torch.Tensor, x: torch.Tensor, a: int, b: int, size: Sequence[int], ws: _Workspace,
            alpha: float) -> None:
    """``acc += alpha * pyr_up(x, size)[rows] x 64`` for the output rows ``[2a, min(2b, H))`` (``acc`` holds
    them): the vertical pass adds straight into ``acc``'s even and odd rows (no full-size temporary; measured
    ~14% faster than adding :func:`_up_rows`. The same for a product with a weight map measured slower: the
    strided-row ``addcmul`` with a broadcast weight costs more than it saves)."""
    up, mid, down, r = _up_rows_h(x, a, b, size, ws)
    ae, ao = acc[..., 0::2, :], acc[..., 1::2, :]
    ae.add_(up, alpha=alpha).add_(down, alpha=alpha).add_(mid, alpha=6.0 * alpha)
    no = r // 2
    ao.add_(mid[..., :no, :], alpha=4.0 * alpha).add_(down[..., :no, :], alpha=4.0 * alpha)


def _up(x: torch.Tensor, size: Sequence[int]) -> torch.Tensor:
    """pyr_up without checks and WITHOUT the final 1/64 (callers fold it into their next op); whole levels, out of
    place (autograd-safe; the no-autograd blend uses :func:`_up_rows`)."""
    *lead, h, w = x.shape
    xp = x.new_empty(*lead, h + 2, w + 2)
    xp[..., 1 : h + 1, 1 : w + 1] = x
    r = 1 if h > 1 else 0
    xp[..., 0:1, 1 : w + 1] = x[..., r : r + 1, :]  # x[-1] = x[1]
    xp[..., h + 1 : h + 2, 1 : w + 1] = x[..., h - 1 : h, :]  # x[h] = x[h-1]
    q = 2 if w > 1 else 1
    xp[..., :, 0:1] = xp[..., :, q : q + 1]
    xp[..., :, w + 1 : w + 2] = xp[..., :, w : w + 1]
    top, mid, bot = xp[..., :-2, :], xp[..., 1:-1, :], xp[..., 2:, :]
    phases = []
    for vv in (top + bot + 6.0 * mid, 4.0 * (mid + bot)):
        le, mm, ri = vv[..., :-2], vv[..., 1:-1], vv[..., 2:]
        phases.append(torch.stack([le + ri + 6.0 * mm, 4.0 * (mm + ri)], dim=-1))
    out = torch.stack(phases, dim=-3).view(*lead, 2 * h, 2 * w)
    th, tw = size
    return out if (th, tw) == (2 * h, 2 * w) else out[..., :th, :tw]


def _check_up_size(shape: Sequence[int], size: object) -> tuple[int, int]:
    h, w = shape[-2:]
    if size is None:
        return 2 * h, 2 * w
    if (
        not isinstance(size, (tuple, list))
        or len(size) != 2
        or not all(isinstance(s, int) and not isinstance(s, bool) for s in size)
    ):
        raise ConfigError(f"size: expected (height, width) ints or None, got {size!r}")
    th, tw = size
    if th not in (2 * h - 1, 2 * h) or tw not in (2 * w - 1, 2 * w):
        raise ShapeError(
            f"size: expected (2H or 2H-1, 2W or 2W-1) = ({2 * h} or {2 * h - 1}, {2 * w} or {2 * w - 1}) for an "
            f"input of H x W = {h} x {w}, got {tuple(size)}"
        )
    return th, tw


def pyr_down(image: torch.Tensor) -> torch.Tensor:
    """Blur with the 5-tap binomial kernel and halve: ``(B, C, H, W) -> (B, C, (H + 1) // 2, (W + 1) // 2)``.

    Same result as ``cv2.pyrDown`` (reflect-101 borders, even samples kept).

    Args:
        image: float tensor ``(B, C, H, W)``, any values.

    Returns:
        the reduced image, dtype and device of ``image``.

    Raises:
        DTypeError / ShapeError: not a 4-D floating-point tensor.

    References:
        P. J. Burt and E. H. Adelson, "The Laplacian pyramid as a compact image code", IEEE Trans. Commun. 31(4),
        1983.

    Example:
        >>> pyr_down(torch.ones(1, 3, 97, 61)).shape
        torch.Size([1, 3, 49, 31])
    """
    _check_image4(image, "image")
    dt = image.dtype
    return _down(image.to(_work(dt))).to(dt)


def pyr_up(image: torch.Tensor, size: tuple[int, int] | None = None) -> torch.Tensor:
    """Upsample by two and blur: ``(B, C, h, w) -> (B, C, H, W)`` with ``H`` in ``(2h - 1, 2h)`` (same for W).

    Same result as ``cv2.pyrUp(image, dstsize=(W, H))``: zeros inserted, blurred with ``4 x [1, 4, 6, 4, 1] / 16``
    under reflect-101 borders, cropped to ``size``. Constants stay constant.

    Args:
        image: float tensor ``(B, C, h, w)``.
        size: output ``(H, W)``; ``None`` = ``(2h, 2w)``.

    Returns:
        the expanded image, dtype and device of ``image``.

    Raises:
        DTypeError / ShapeError: not a 4-D floating-point tensor, or ``size`` not ``2n`` / ``2n - 1``.
        ConfigError: ``size`` is not a pair of ints.

    Example:
        >>> pyr_up(torch.ones(1, 1, 49, 31), (97, 61)).shape
        torch.Size([1, 1, 97, 61])
    """
    _check_image4(image, "image")
    size = _check_up_size(image.shape, size)
    dt = image.dtype
    return _up(image.to(_work(dt)), size).mul(1.0 / 64.0).to(dt)


def default_levels(height: int, width: int) -> int:
    """OpenCV's pyramid depth for ``H x W``: ``floor(log2(min(H, W))) + 1`` levels (full size included).

    Example:
        >>> default_levels(768, 1024), default_levels(720, 1080), default_levels(1, 5)
        (10, 10, 1)
    """
    m = min(check_int(height, "height", minimum=1), check_int(width, "width", minimum=1))
    return int(math.log(m) / math.log(2.0)) + 1


def _resolve_levels(levels: int | None, h: int, w: int) -> int:
    if levels is None:
        return default_levels(h, w)
    return check_int(levels, "levels", minimum=1)


def gaussian_pyramid(image: torch.Tensor, *, levels: int | None = None) -> list[torch.Tensor]:
    """Gaussian pyramid ``[G_0 = image, G_1 = pyr_down(G_0), ...]`` of ``levels`` images.

    ``(B, C, H, W) -> [(B, C, H, W), (B, C, (H + 1) // 2, (W + 1) // 2), ...]`` (as ``cv2.buildPyramid`` with
    ``maxlevel = levels - 1``). Levels may shrink to 1 x 1 and stay there.

    Args:
        image: float tensor ``(B, C, H, W)``.
        levels: number of levels (>= 1, the input included); ``None`` = :func:`default_levels`.

    Returns:
        list of ``levels`` tensors, dtype and device of ``image`` (level 0 is ``image`` itself, not a copy).

    Raises:
        DTypeError / ShapeError: bad ``image``.
        ConfigError: bad ``levels``.

    Example:
        >>> [tuple(g.shape[-2:]) for g in gaussian_pyramid(torch.rand(1, 3, 13, 8), levels=4)]
        [(13, 8), (7, 4), (4, 2), (2, 1)]
    """
    _check_image4(image, "image")
    n = _resolve_levels(levels, *image.shape[-2:])
    dt, wk = image.dtype, _work(image.dtype)
    pyr = [image]
    cur = image.to(wk)
    for _ in range(n - 1):
        cur = _down(cur)
        pyr.append(cur.to(dt))
    return pyr


def laplacian_pyramid(image: torch.Tensor, *, levels: int | None = None) -> list[torch.Tensor]:
    """Laplacian pyramid ``[G_0 - up(G_1), ..., G_{L-2} - up(G_{L-1}), G_{L-1}]``.

    ``(B, C, H, W) -> list of levels``, sizes as in :func:`gaussian_pyramid`; the last level is the Gaussian
    residual, so :func:`laplacian_collapse` returns ``image`` (exact up to rounding).

    Args:
        image: float tensor ``(B, C, H, W)``.
        levels: number of levels (>= 1); ``None`` = :func:`default_levels`.

    Returns:
        list of ``levels`` tensors, dtype and device of ``image``.

    Raises:
        DTypeError / ShapeError: bad ``image``.
        ConfigError: bad ``levels``.

    References:
        P. J. Burt and E. H. Adelson, "The Laplacian pyramid as a compact image code", IEEE Trans. Commun. 31(4),
        1983.

    Example:
        >>> x = torch.rand(2, 3, 97, 61)
        >>> torch.allclose(laplacian_collapse(laplacian_pyramid(x)), x, atol=1e-6)
        True
    """
    _check_image4(image, "image")
    n = _resolve_levels(levels, *image.shape[-2:])
    dt, wk = image.dtype, _work(image.dtype)
    cur = image.to(wk)
    out = []
    for _ in range(n - 1):
        nxt = _down(cur)
        out.append(torch.add(cur, _up(nxt, tuple(cur.shape[-2:])), alpha=-1.0 / 64.0).to(dt))
        cur = nxt
    out.append(cur.to(dt))
    return out


def laplacian_collapse(pyramid: Sequence[torch.Tensor]) -> torch.Tensor:
    """Reconstruct an image from its Laplacian pyramid: ``G_l = L_l + pyr_up(G_{l+1})`` from coarse to fine.

    ``[(B, C, H, W), (B, C, (H + 1) // 2, ...), ...] -> (B, C, H, W)``.

    Args:
        pyramid: non-empty list of float tensors ``(B, C, h_l, w_l)`` whose sizes follow :func:`pyr_down`.

    Returns:
        the image ``(B, C, H, W)``, dtype and device of the first level.

    Raises:
        DTypeError / ShapeError: a level is not a float 4-D tensor or its size does not fit the level above.

    Example:
        >>> pyr = laplacian_pyramid(torch.rand(1, 1, 16, 16), levels=3)
        >>> laplacian_collapse(pyr).shape
        torch.Size([1, 1, 16, 16])
    """
    if not isinstance(pyramid, (list, tuple)) or not pyramid:
        raise ShapeError(f"pyramid: expected a non-empty list of (B, C, h, w) tensors, got {type(pyramid).__name__}")
    for i, lvl in enumerate(pyramid):
        _check_image4(lvl, f"pyramid[{i}]")
    dt = pyramid[0].dtype
    wk = _work(dt)
    cur = pyramid[-1].to(wk)
    for i in range(len(pyramid) - 2, -1, -1):
        fine = pyramid[i]
        if fine.shape[:-2] != cur.shape[:-2] or (fine.shape[-2] + 1) // 2 != cur.shape[-2] or (
            fine.shape[-1] + 1
        ) // 2 != cur.shape[-1]:
            raise ShapeError(
                f"pyramid[{i + 1}]: expected shape {(*fine.shape[:-2], (fine.shape[-2] + 1) // 2, (fine.shape[-1] + 1) // 2)} "
                f"to follow pyramid[{i}] of shape {tuple(fine.shape)}, got {tuple(cur.shape)}"
            )
        cur = torch.add(fine.to(wk), _up(cur, tuple(fine.shape[-2:])), alpha=1.0 / 64.0)
    return cur.to(dt)


def laplacian_blend(
    images: torch.Tensor, weights: torch.Tensor, *, levels: int | None = None
) -> torch.Tensor:
    """Multiresolution blend: ``sum_n L_l(image_n) * G_l(weight_n)`` at every level ``l``, then collapse.

    ``(B, N, C, H, W), (B, N, 1 or C, H, W) -> (B, C, H, W)``. Weights are used as given (normalise them over N
    first, e.g. :func:`~torchhdr.fusion.mertens_weights`); with weights summing to one everywhere and all frames
    equal, the result is that frame. Without autograd: the reduced frames and weight maps of all N frames (1/3 of
    the stack's size, all levels together) plus the result; each level is written in one pass over its rows, chunk
    by chunk in reused buffers, with every frame's term ``(G_l - pyr_up(G_{l+1})) * P_l`` added while the chunk is
    in cache (nothing full-size but the result is written). With autograd: whole levels, out of place, one blended
    pyramid plus one frame's Gaussian levels at a time. Computed in float32 (float64 stays float64), returned in
    the dtype of ``images``.

    Args:
        images: stack ``(B, N, C, H, W)`` (any finite values).
        weights: ``(B, N, 1, H, W)`` (shared by the channels) or ``(B, N, C, H, W)``, finite.
        levels: number of pyramid levels (>= 1); ``None`` = :func:`default_levels` (``floor(log2(min(H, W))) + 1``,
            OpenCV's depth). ``levels=1`` is a plain per-pixel weighted sum.

    Returns:
        blended image ``(B, C, H, W)``, dtype and device of ``images``.

    Raises:
        DTypeError / ShapeError / ValueRangeError: bad shapes, dtypes or non-finite values.
        DeviceError: ``weights`` on another device.
        ConfigError: bad ``levels``.

    References:
        P. J. Burt and E. H. Adelson, "A multiresolution spline with application to image mosaics", ACM TOG 2(4),
        1983; T. Mertens, J. Kautz, F. Van Reeth, "Exposure fusion", Pacific Graphics 2007 (section 3.2).

    Example:
        >>> x = torch.rand(1, 1, 3, 20, 30).expand(1, 4, 3, 20, 30)
        >>> w = torch.full((1, 4, 1, 20, 30), 0.25)
        >>> torch.allclose(laplacian_blend(x, w), x[:, 0], atol=1e-6)
        True
    """
    check_stack(images, ldr=False)
    check_float(weights, "weights")
    check_ndim(weights, 5, "weights", "(B, N, 1 or C, H, W)")
    b, n, c, h, w = images.shape
    if weights.shape[:2] != (b, n) or weights.shape[2] not in (1, c) or weights.shape[3:] != (h, w):
        raise ShapeError(
            f"weights: expected (B, N, 1 or C, H, W) = ({b}, {n}, 1 or {c}, {h}, {w}) to match images, "
            f"got {tuple(weights.shape)}"
        )
    check_same_device("images", images, "weights", weights)
    check_values(weights, "weights")
    if h < 1 or w < 1:
        raise ShapeError(f"images: expected H, W >= 1, got shape {tuple(images.shape)}")
    nl = _resolve_levels(levels, h, w)
    return _blend(images, weights, nl)


#: levels at most this many pixels are processed for all frames at once (saves per-op overhead on tiny tensors)
_BATCH_PIXELS = 64 * 64


def _blend(images: torch.Tensor, weights: torch.Tensor, nl: int) -> torch.Tensor:
    """laplacian_blend without checks. Without autograd: :func:`_blend_ws`.
    With autograd (whole levels, out of place): one blended pyramid, frames accumulated one by one (fine levels),
    then all frames at once for the coarse levels (small tensors)."""
    b, n, c, h, w = images.shape
    dt, wk = images.dtype, _work(images.dtype)
    if b == 0:
        return images.new_zeros(0, c, h, w)
    if not (torch.is_grad_enabled() and (images.requires_grad or weights.requires_grad)):
        return _blend_ws(images, weights, nl, _Workspace(images.device, wk)).to(dt)
    sizes = _sizes(h, w, nl)
    split = next((i for i, (hh, ww) in enumerate(sizes) if hh * ww <= _BATCH_PIXELS), nl - 1)
    acc: list[torch.Tensor] = []
    rest_g, rest_p = [], []
    for k in range(n):
        g = images[:, k].to(wk)
        p = weights[:, k].to(wk)
        for lvl in range(split):
            g_next, p_next = _down(g), _down(p)
            lap = g - _up(g_next, sizes[lvl]) * (1.0 / 64.0)
            if k == 0:
                acc.append(lap * p)
            else:
                acc[lvl].addcmul_(lap, p)  # in place on our own buffer (autograd-safe)
            g, p = g_next, p_next
        rest_g.append(g)
        rest_p.append(p)
    coarse = _blend_small(torch.stack(rest_g, dim=1), torch.stack(rest_p, dim=1), sizes[split:])
    del rest_g, rest_p
    out = coarse
    for lvl in range(split - 1, -1, -1):
        out = acc[lvl].add_(_up(out, sizes[lvl]), alpha=1.0 / 64.0)
        acc[lvl + 1 :] = []  # free the coarser levels
    return out.to(dt)


def _sizes(h: int, w: int, nl: int) -> list[tuple[int, int]]:
    sizes = [(h, w)]
    for _ in range(nl - 1):
        sizes.append(((sizes[-1][0] + 1) // 2, (sizes[-1][1] + 1) // 2))
    return sizes


@functools.lru_cache(maxsize=128)
def _level_matrices(
    h: int, w: int, dtype: torch.dtype, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """pyr_down and pyr_up of an ``h x w`` level as separable matrices ``(Dy, Dx, Uy, Ux)``:
    ``pyr_down(x) = Dy @ x @ Dx`` (``Dy`` ``(h_1, h)``, ``Dx`` ``(w, w_1)``) and
    ``pyr_up(y, (h, w)) = Uy @ y @ Ux`` (back to this level), reflect-101 borders and all. Built by applying
    the stencils (:func:`_down`, :func:`_up`) to unit impulses, so the two forms are the same operator (the 5-tap
    binomial is separable, and so is its border handling); their entries are multiples of 1/16 and 1/8, exact in
    any float dtype. Cached per size (small levels only: a matrix costs ``h h_1 + w w_1`` entries)."""
    def impulses(n: int) -> torch.Tensor:
        return torch.eye(n, dtype=torch.float64)

    h1, w1 = (h + 1) // 2, (w + 1) // 2
    dy = _down(impulses(h).view(h, h, 1))[..., 0].t()  # column i: the response to row impulse i
    dx = _down(impulses(w).view(w, 1, w))[:, 0, :]
    uy = _up(impulses(h1).view(h1, h1, 1), (h, 1))[..., 0].t() / 64.0
    ux = _up(impulses(w1).view(w1, 1, w1), (1, w))[:, 0, :] / 64.0
    return tuple(m.to(dtype=dtype, device=device).contiguous() for m in (dy, dx, uy, ux))


def _blend_small(g: torch.Tensor, p: torch.Tensor, sizes: Sequence[tuple[int, int]]) -> torch.Tensor:
    """Blend + collapse of small levels ``(B, N, C, h, w)`` (work dtype), all frames at once on whole levels:
    ``len(sizes)`` levels, ``sizes[0] = (h, w)``. Each pyr_down / pyr_up is two small matrix products
    (:func:`_level_matrices`; frames and weights reduced together): about 10 ops per level instead of ~60 stencil
    ops (these levels hold at most :data:`_BATCH_PIXELS` pixels, so their cost is the number of ops, not the
    arithmetic). Autograd-safe."""
    b, n, c = g.shape[:3]
    gp = torch.cat([g, p], dim=2).flatten(0, 1)  # (B N, C + Cw, h, w)
    acc: list[torch.Tensor] = []
    for lvl in range(len(sizes)):
        cur_g, cur_p = gp[:, :c], gp[:, c:]
        if lvl < len(sizes) - 1:
            dy, dx, uy, ux = _level_matrices(*sizes[lvl], gp.dtype, gp.device)
            gp_next = dy @ gp @ dx
            lap = cur_g - uy @ gp_next[:, :c] @ ux
        else:
            gp_next = None
            lap = cur_g
        acc.append((lap.unflatten(0, (b, n)) * cur_p.unflatten(0, (b, n))).sum(dim=1))
        gp = gp_next
    out = acc[-1]
    for lvl in range(len(sizes) - 2, -1, -1):
        _, _, uy, ux = _level_matrices(*sizes[lvl], out.dtype, out.device)
        out = acc[lvl].add_(uy @ out @ ux)
    return out


def _blend_ws(
    images: torch.Tensor,
    weights: torch.Tensor | None,
    nl: int,
    ws: _Workspace,
    top: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """laplacian_blend without autograd, level by level from coarse to fine, result ``(B, C, H, W)`` in the work
    dtype. Reduce every frame and weight map once (``G_1``, ``P_1``, all frames kept), blend the coarser levels
    recursively into ``R_1`` (the collapsed blend of levels >= 1), then ONE pass over the full-size rows, chunk by
    chunk: ``out = up(R_1) + sum_n (G_0,n - up(G_1,n)) P_0,n``. The chunk of ``out`` stays in cache while every
    frame is added, so each full-size image, weight map and the result are streamed once in that pass (the
    Laplacian levels and the blended pyramid are never written whole). ``top = (G_1, P_1, L)``: the full-size
    level already done by the caller (``L = sum_n P_0,n (G_0,n - up(G_1,n))``, computed while its rows were in
    cache: :func:`~torchhdr.fusion.mertens._fuse_top` with :func:`_lap_term`); ``L`` becomes the result and the
    pass only adds ``up(R_1)`` (``weights`` is unused then). Levels of at most 64 x 64 pixels:
    :func:`_blend_small`."""
    b, n, c, h, w = images.shape
    wk = ws.dtype
    if top is None and (nl == 1 or h * w <= _BATCH_PIXELS):
        return _blend_small(images.to(wk), weights.to(wk), _sizes(h, w, nl))
    h1 = (h + 1) // 2
    if top is not None:
        g1, p1, out = top
    else:
        g1 = torch.empty(b, n, c, h1, (w + 1) // 2, dtype=wk, device=images.device)
        p1 = torch.empty(b, n, weights.shape[2], h1, (w + 1) // 2, dtype=wk, device=images.device)
        if images.is_contiguous() and weights.is_contiguous() and images.dtype == weights.dtype == wk:
            _down(images.flatten(1, 2), ws, out=g1.flatten(1, 2))  # all frames in one call (1T: 2-4% faster)
            _down(weights.flatten(1, 2), ws, out=p1.flatten(1, 2))
        else:
            for k in range(n):
                _down(images[:, k].to(wk), ws, out=g1[:, k])
                _down(weights[:, k].to(wk), ws, out=p1[:, k])
        out = torch.empty(b, c, h, w, dtype=wk, device=images.device)
    r1 = _blend_ws(g1, p1, nl - 1, ws)
    frames = [] if top is not None else [(g1[:, k], images[:, k], weights[:, k]) for k in range(n)]
    step = _up_step(g1[:, 0])
    for a in range(0, h1, step):
        e = min(h1, a + step)
        r0, rows = 2 * a, min(2 * e, h) - 2 * a
        oc = out.narrow(-2, r0, rows)
        if top is not None:
            _up_add(oc, r1, a, e, (h, w), ws, 1.0 / 64.0)
        else:
            torch.mul(_up_rows(r1, a, e, (h, w), ws), _sc(1.0 / 64.0, oc), out=oc)
        for g1k, xk, pk in frames:
            up = _up_rows(g1k, a, e, (h, w), ws)
            lap = torch.add(xk.narrow(-2, r0, rows), up, alpha=-1.0 / 64.0, out=up)
            oc.addcmul_(lap, pk.narrow(-2, r0, rows))
    return out


def _lap_term(
    acc: torch.Tensor,
    frames: Sequence[tuple[torch.Tensor, torch.Tensor]],
    a: int,
    e: int,
    size: Sequence[int],
    ws: _Workspace,
    offset: int = 0,
) -> None:
    """``acc[rows] -= sum_n up(G_1,n)[rows] P_0,n[rows] / 64`` for the full-size rows ``[2a, min(2e, H))``:
    ``frames`` pairs ``(G_1,n (B, C, h_1, w_1), P_0,n)``, ``P_0,n`` ``(B, 1 or C, rows, W)`` holding the rows from
    ``offset`` on (the weights' window in :func:`~torchhdr.fusion.mertens._fuse_top`); reads ``G_1`` rows
    ``a - 1 .. e``. With
    ``acc = sum_n P_0,n G_0,n`` this completes the blend's full-size Laplacian term (``top`` of :func:`_blend_ws`)."""
    step = _up_step(frames[0][0])
    h = size[0]
    for a0 in range(a, e, step):
        e0 = min(e, a0 + step)
        r0, rows = 2 * a0, min(2 * e0, h) - 2 * a0
        oc = acc.narrow(-2, r0, rows)
        for g1k, pk in frames:
            oc.addcmul_(_up_rows(g1k, a0, e0, size, ws), pk.narrow(-2, r0 - offset, rows), value=-1.0 / 64.0)
