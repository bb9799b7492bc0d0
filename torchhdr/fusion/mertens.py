"""Exposure fusion (Mertens, Kautz & Van Reeth 2007): blend the frames of a stack straight into a display image.

No response curve, no radiance, no tone mapping: every pixel of every frame gets a quality weight

    W_n = C_n ^ w_C  *  S_n ^ w_S  *  E_n ^ w_E

from its contrast ``C`` (absolute response of a 3 x 3 Laplacian filter on the grey image), saturation ``S``
(standard deviation of R, G, B) and well-exposedness ``E`` (``prod_c exp(-(x_c - 0.5)^2 / (2 sigma^2))``, sigma 0.2);
the weights are normalised over the N frames (``(W_n + eps) / sum_k (W_k + eps)``, eps = 1e-12 as in OpenCV) and
the frames are blended in a Laplacian pyramid with the Gaussian pyramid of their weights (seed 002, section 3.3.2:
"the weight maps are smoothed by a Gaussian pyramid while the images are decomposed into Laplacian pyramids").

``FuseMertens(**preset)`` with the ``opencv`` preset (``configs/ops/fusion/opencv.yaml``: exponents 1, 1, 0, grey
with OpenCV's channel order, ``arithmetic="opencv"``, no clipping) reproduces ``cv2.createMergeMertens().process``
on 8-bit BGR frames (measured: within 2e-4/255 on every scene of ../shared/data/fusion and on the memorial stack):
same Laplacian (``[[0, 1, 0], [1, -4, 1], [0, 1, 0]]``, reflect-101 borders), same pyramid depth
``floor(log2(min(H, W)))`` below the full size, same pyrDown / pyrUp, and the weights computed in OpenCV's float32
operation order. That last part matters: in flat regions every measure is zero in exact arithmetic, OpenCV's values
there are rounding noise (~1e-7, or exactly 0) next to its 1e-12 floor, and the normalised weights follow the noise
(plain float arithmetic differs from cv2 by up to 150/255 on those pixels). OpenCV's saturation is
``sqrt(sum_c (x_c - mean)^2)``, ``sqrt(C)`` x the standard deviation that the default arithmetic uses (a constant
factor, removed by the normalisation).

Without autograd :func:`fuse_mertens` computes the blend's full-size level in one pass over cache-sized chunks of
rows (:func:`_fuse_top`): per chunk the frames' first reduction, the normalised weights and ``sum_n w_n x_n``, then,
a few rows behind, the weights' reduction and ``- sum_n w_n up(G_1,n)``; the weights live in a small window of rows,
so only the result is written full size. The coarser levels follow (:func:`~torchhdr.fusion.pyramids._blend_ws`).
uint8 frames (the codes ``z = 255 x`` read from 8-bit files) are converted chunk by chunk inside that pass.
"""

from __future__ import annotations

import functools

import torch

from ..color.luminance import LUMINANCE_WEIGHTS
from ..core.checks import (
    check_choice,
    check_frames,
    check_mask,
    check_positive,
    check_same_device,
)
from ..core.errors import ConfigError, ShapeError
from ..core.registry import HDROp, register_op
from . import pyramids as _pyr
from .pyramids import (
    _blend,
    _down_rows_ws,
    _reflect_list,
    _resolve_levels,
    _sc,
    _work,
    _Workspace,
)

__all__ = [
    "ARITHMETIC",
    "GREY_WEIGHTS",
    "FuseMertens",
    "MertensWeights",
    "fuse_mertens",
    "mertens_weights",
    "opencv_levels",
]

#: named grey conversions (weights of R, G, B in torchhdr's RGB channel order)
GREY_WEIGHTS: dict[str, tuple[float, float, float]] = {
    "bt601": LUMINANCE_WEIGHTS["bt601"],  # (0.299, 0.587, 0.114)
    "rec709": LUMINANCE_WEIGHTS["rec709"],
    "mean": (1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0),
    # cv2.MergeMertens converts with COLOR_RGB2GRAY, but OpenCV frames are BGR: blue gets 0.299, red 0.114
    "opencv": (0.114, 0.587, 0.299),
}

#: how the weights are computed: plain float arithmetic, or cv2.MergeMertens' float32 operation order
ARITHMETIC = ("default", "opencv")

#: added to every frame's weight before normalising (OpenCV's constant): flat regions get equal weights
_EPS = 1e-12

Grey = str | tuple | list


def _check_grey(grey: object) -> tuple[float, float, float]:
    if isinstance(grey, str):
        if grey not in GREY_WEIGHTS:
            raise ConfigError(f"grey: expected one of {', '.join(map(repr, GREY_WEIGHTS))} or 3 weights, got {grey!r}")
        return GREY_WEIGHTS[grey]
    if isinstance(grey, (tuple, list)) and len(grey) == 3:
        vals = tuple(check_positive(g, "grey weight", allow_zero=True) for g in grey)
        if sum(vals) <= 0:
            raise ConfigError(f"grey: expected non-negative weights with a positive sum, got {list(grey)!r}")
        return vals  # type: ignore[return-value]
    raise ConfigError(f"grey: expected one of {', '.join(map(repr, GREY_WEIGHTS))} or 3 weights (R, G, B), got {grey!r}")


def _check_args(
    contrast: object, saturation: object, exposedness: object, sigma: object, grey: object, arithmetic: object
):
    check_choice(arithmetic, "arithmetic", ARITHMETIC)
    return (
        check_positive(contrast, "contrast", allow_zero=True),
        check_positive(saturation, "saturation", allow_zero=True),
        check_positive(exposedness, "exposedness", allow_zero=True),
        check_positive(sigma, "sigma"),
        _check_grey(grey),
    )


def _check_channels(images: torch.Tensor) -> None:
    if images.shape[2] not in (1, 3):
        raise ShapeError(f"images: expected C = 1 (grey) or 3 (RGB) channels, got shape {tuple(images.shape)}")


@functools.lru_cache(maxsize=64)
def _f32(v: float) -> float:
    """``v`` rounded to float32 (OpenCV's float constants); cached (called per chunk)."""
    return float(torch.tensor(v, dtype=torch.float32))


def opencv_levels(images: torch.Tensor) -> torch.Tensor:
    """float32 frames as cv2.MergeMertens sees them: 8-bit levels ``q = round(255 x)`` times ``float32(1 / 255)``.

    ``(...) -> (...)`` float32. OpenCV's ``convertTo(CV_32F, 1 / 255)`` differs from ``q / 255`` in the last bit for
    about half the levels, which changes its rounding noise (see :func:`mertens_weights`).

    Example:
        >>> opencv_levels(torch.tensor([0.0, 1.0, 128 / 255])).mul(255).round().tolist()
        [0.0, 255.0, 128.0]
    """
    q = images.to(torch.float32).mul(255.0).round_()
    return q.mul_(_f32(1.0 / 255.0))


#: pixels per chunk of rows (all frames together) in the weight pass, per CPU thread
#: (:func:`~torchhdr.fusion.pyramids._chunk_scale`): the chunk stays in cache while ~35 ops run on it and the
#: blend's first level is computed from it; measured best at 1024x768, N = 3, 1 and 2 threads (2^16: ~8% slower)
_CHUNK_PIXELS = 1 << 17


def _from_codes(codes: torch.Tensor, arithmetic: str) -> torch.Tensor:
    """float32 frames of uint8 codes ``z = 255 x``: ``z / 255``, or for ``opencv`` OpenCV's levels
    ``z * float32(1 / 255)`` (:func:`opencv_levels` leaves them unchanged)."""
    if arithmetic == "opencv":
        return codes * _sc(_f32(1.0 / 255.0), codes, torch.float32)
    return codes / _sc(255.0, codes, torch.float32)


def _fill_masked(images: torch.Tensor, mask: torch.Tensor, arithmetic: str) -> torch.Tensor:
    """The frames with every masked pixel (``mask`` ``(B, N, 1 or C, H, W)`` False; per-channel masks: a pixel is
    valid where all its channels are) replaced by the mean of the frames valid there (0 where none is), so that
    nothing downstream reads a masked value: the contrast of the valid neighbours (a 3 x 3 Laplacian) and the
    frames' Laplacian pyramids would otherwise carry e.g. the black border a warp leaves into the valid pixels and
    every coarser level. ``images`` itself when nothing is masked; uint8 codes become their float frames
    (:func:`_from_codes`). A new tensor otherwise (the input is never modified)."""
    m = mask.all(dim=2, keepdim=True) if mask.shape[2] > 1 else mask
    if bool(m.all()):
        return images
    x = _from_codes(images, arithmetic) if images.dtype == torch.uint8 else images
    mf = m.to(x.dtype)
    total = x[:, 0] * mf[:, 0]
    for k in range(1, x.shape[1]):
        total = total.addcmul_(x[:, k], mf[:, k]) if not total.requires_grad else total.addcmul(x[:, k], mf[:, k])
    mean = total / mf.sum(dim=1).clamp_min_(1.0)
    return torch.where(m, x, mean.unsqueeze(1))


def _rows(x: torch.Tensor, r0: int, r1: int) -> torch.Tensor:
    """Rows ``r0 - 1 .. r1`` of ``x`` (..., H, W) with reflect-101 beyond the image."""
    h = x.shape[-2]
    if r0 >= 1 and r1 + 1 <= h:
        return x[..., r0 - 1 : r1 + 1, :]
    idx = _reflect_list(h, range(r0 - 1, r1 + 1))
    return x.index_select(-2, torch.tensor(idx, device=x.device))


def _chunk_weight(
    xh: torch.Tensor, wc: float, ws: float, we: float, sigma: float, gw: tuple[float, float, float], opencv: bool
) -> torch.Tensor:
    """Unnormalised weight plus eps ``(B, 1, R, W)`` of a chunk of rows ``xh`` ``(B, C, R + 2, W)`` (one halo row
    above and below; work dtype, float32 for ``opencv``).

    ``opencv`` replays cv2.MergeMertens' float32 operation order. Where a measure is zero in exact arithmetic (flat
    or grey regions) OpenCV's value is rounding noise (~1e-7) or exactly zero depending on that order, and its
    normalised weights follow the noise; the same order gives the same noise: 8-bit levels times float32(1/255),
    grey ``fma(R, w_R, fma(B, w_B, G w_G))`` (its SIMD ``cvtColor``), Laplacian
    ``(((up + left) - 4 centre) + right) + down`` (``filter2D`` over the kernel's non-zero taps), mean
    ``((B + G) + R) * float32(1/3)``, saturation ``sqrt(((dB^2 + dG^2) + dR^2))``.

    Both paths (this one and :func:`_chunk_weight_into`) take the square root of the saturation floored at the
    dtype's ``tiny`` (exact zeros, i.e. grey pixels: ATen's CPU sqrt measured ~9x slower on zeros, and its slope
    is infinite there, which gave NaN gradients; the floor adds at most ``1e-19`` to a weight that carries
    ``+ 1e-12``) and form the last product together with the ``+ 1e-12`` (one ``addcmul``). Returns ``W + eps``."""
    ip = not (torch.is_grad_enabled() and xh.requires_grad)  # in place only where autograd does not need inputs
    if opencv:
        xh = opencv_levels(xh)
    b, c, rr, w = xh.shape
    xi = xh[..., 1:-1, :]
    factors = []
    if wc != 0.0:
        gp = xh.new_empty(b, 1, rr, w + 2)
        gi = gp[..., 1 : w + 1]
        if c == 1:
            gi.copy_(xh)
        elif opencv:
            t64 = torch.mul(xh[:, 1:2], _f32(gw[1])).double()
            t64.add_(xh[:, 2:3], alpha=_f32(gw[2]))  # exact product, one rounding in float64, then to float32
            gi.copy_(t64)
            t64.copy_(gi).add_(xh[:, 0:1], alpha=_f32(gw[0]))
            gi.copy_(t64)
            del t64
        else:
            gi.copy_(xh[:, 0:1] * gw[0])
            gi.add_(xh[:, 1:2], alpha=gw[1]).add_(xh[:, 2:3], alpha=gw[2])
        q = 2 if w > 1 else 1
        gp[..., 0:1] = gp[..., q : q + 1]
        gp[..., w + 1 : w + 2] = gp[..., w - 1 : w] if w > 1 else gp[..., 1:2]
        lap = gp[..., :-2, 1:-1] + gp[..., 1:-1, :-2]
        lap.add_(gp[..., 1:-1, 1:-1], alpha=-4.0).add_(gp[..., 1:-1, 2:]).add_(gp[..., 2:, 1:-1])
        del gp, gi
        lap = lap.abs_() if ip else lap.abs()
        factors.append(lap if wc == 1.0 else (lap.pow_(wc) if ip else lap.pow(wc)))
    if ws != 0.0 and c == 3:
        if opencv:
            red, green, blue = xi[:, 0:1], xi[:, 1:2], xi[:, 2:3]
            mean = blue + green
            mean.add_(red).mul_(_f32(1.0 / 3.0))
            d = blue - mean
            sat = d.mul_(d) if ip else d * d
            for ch in (green, red):  # sat + d^2 in one op (addcmul), as the fast path
                d = ch - mean
                sat = sat.addcmul_(d, d) if ip else torch.addcmul(sat, d, d)
        else:
            d = xi - xi.mean(dim=1, keepdim=True)
            d = d.square_() if ip else d.square()
            sat = d.mean(dim=1, keepdim=True)
        tiny = torch.finfo(sat.dtype).tiny  # see _chunk_weight_into
        sat = sat.clamp_min_(tiny).sqrt_() if ip else sat.clamp_min(tiny).sqrt()
        if ws != 1.0:
            sat = sat.pow_(ws) if ip else sat.pow(ws)
        factors.append(sat)
    if we != 0.0:
        d = xi - 0.5
        d = d.square_() if ip else d.square()
        e = d.sum(dim=1, keepdim=True).mul_(-we / (2.0 * sigma * sigma))
        e = e.exp_() if ip else e.exp()  # prod_c exp(-(x_c - 0.5)^2 / (2 sigma^2)) ^ we
        factors.append(e)
    eps = torch.tensor(_EPS, dtype=xi.dtype, device=xi.device)
    if not factors:
        return torch.ones_like(xi[:, :1]).add_(eps)
    wt = factors[0]
    for f in factors[1:-1]:
        wt = wt.mul_(f) if ip else wt * f
    if len(factors) == 1:
        return wt.add_(eps) if ip else wt + eps
    return torch.addcmul(eps, wt, factors[-1])  # the last product and + eps in one op, as the fast path


@functools.lru_cache(maxsize=16)
def _fused_add(device: torch.device) -> bool:
    """Whether ``torch.add(c, a, alpha=w)`` rounds once (a fused multiply-add) in float32 on ``device``.

    OpenCV's grey conversion is ``fma(R, w_R, fma(B, w_B, G w_G))``; where ATen's kernel is fused (AVX2 / AVX-512
    builds on CPU, CUDA) two float32 ``add(alpha=)`` calls reproduce it, otherwise the weights take the float64
    route. Probed once per device on 8-bit levels, contiguous and strided with vector tails: True only if the
    fused result is bit-exact everywhere AND separate rounding would differ somewhere (the probe discriminates)."""
    g = torch.Generator().manual_seed(0)
    q = torch.randint(0, 256, (3, 5, 70), generator=g).to(torch.float32).mul_(_f32(1.0 / 255.0)).to(device)
    a, c = q[0, :, 1:68], q[1, :, 1:68]
    w = _f32(0.114)
    fused = torch.add(c, a, alpha=w)
    exact = c.double().add_(a.double() * w).float()  # exact product (48 bits), one rounding in float64
    separate = c + a * w
    return bool(torch.equal(fused, exact)) and not bool(torch.equal(separate, exact))


def _chunk_views(
    f: int, c: int, rr: int, w: int, space: _Workspace, space64: _Workspace | None
) -> dict[str, torch.Tensor]:
    """Workspace views of one chunk shape for :func:`_chunk_weight_into` (cached in ``space.plans``: every view is
    a Python-level op, and all chunks but the last share their shape)."""
    key = ("weights", f, c, rr, w)
    v = space.plans.get(key)
    if v is not None:
        return v
    r = rr - 2
    src = space.get("src", (f, c, rr, w))
    gp = space.get("gp", (f, 1, rr, w + 2))
    xi = src[..., 1:-1, :]
    q = 2 if w > 1 else 1
    v = {
        "src": src, "xi": xi, "gp": gp, "gi": gp[..., 1 : w + 1],
        "pad_l": (gp[..., 0:1], gp[..., q : q + 1]),
        "pad_r": (gp[..., w + 1 : w + 2], gp[..., w - 1 : w] if w > 1 else gp[..., 1:2]),
        "lap": (gp[..., :-2, 1:-1], gp[..., 1:-1, :-2], gp[..., 1:-1, 1:-1], gp[..., 1:-1, 2:], gp[..., 2:, 1:-1]),
        # the mean reuses the grey's buffer (free once the contrast is done): a smaller working set in cache
        "sat": space.get("sat", (f, 1, r, w)), "mean": space.get("gp", (f, 1, r, w)),
        "dev": space.get("dev", (f, 1, r, w)), "d3": space.get("d3", (f, c, r, w)),
        "expo": space.get("expo", (f, 1, r, w)),
    }
    if c == 3:
        v["rgb"] = (src[:, 0:1], src[:, 1:2], src[:, 2:3])
        v["rgb_i"] = (xi[:, 0:1], xi[:, 1:2], xi[:, 2:3])
    if space64 is not None:
        v["t64"] = space64.get("t64", (f, 1, rr, w))
    space.plans[key] = v
    return v


def _chunk_weight_into(
    xh: torch.Tensor,
    out: torch.Tensor,
    space: _Workspace,
    space64: _Workspace | None,
    wc: float,
    ws: float,
    we: float,
    sigma: float,
    gw: tuple[float, float, float],
    opencv: bool,
    levels: bool = True,
) -> None:
    """:func:`_chunk_weight` without autograd: ``W + eps`` of the chunk written into ``out`` ``(F, 1, R, W)``,
    every temporary a view of a reused workspace buffer (no allocation, the chunk stays in cache). Same operations
    in the same order, so bit-identical; the opencv grey uses two fused float32 ``add(alpha=)`` where
    :func:`_fused_add` holds (``space64`` is None), else the float64 route. ``levels=False``: ``xh`` already
    holds the frames in the work dtype (for ``opencv`` OpenCV's 8-bit levels, on which :func:`opencv_levels` is an
    identity: a chunk buffer of converted uint8 codes; otherwise rows of the float frames themselves) and is read
    in place (only the workspace buffers are written)."""
    f, c, rr, w = xh.shape
    v = _chunk_views(f, c, rr, w, space, space64)
    src, xi = v["src"], v["xi"]
    rgb, rgb_i = v.get("rgb"), v.get("rgb_i")
    if opencv and levels:  # 8-bit levels (the source chunk is read once; everything after runs in cache)
        torch.mul(xh, _sc(255.0, src), out=src).round_().mul_(_sc(_f32(1.0 / 255.0), src))
    elif levels:
        src.copy_(xh)
    else:  # xh is already a cache-sized buffer of the caller's: read it in place
        src, xi = xh, xh[..., 1:-1, :]
        if c == 3:
            rgb = (src[:, 0:1], src[:, 1:2], src[:, 2:3])
            rgb_i = (xi[:, 0:1], xi[:, 1:2], xi[:, 2:3])
    have, last = False, None  # last: a factor still to be multiplied in, together with + eps
    if wc != 0.0:
        gi = v["gi"]
        if c == 1:
            gi.copy_(src)
        else:
            red, green, blue = rgb
            if opencv and space64 is None:  # fma(R, w_R, fma(B, w_B, G w_G)) in two fused float32 calls
                torch.mul(green, _sc(_f32(gw[1]), gi), out=gi)
                gi.add_(blue, alpha=_f32(gw[2])).add_(red, alpha=_f32(gw[0]))
            elif opencv:
                t64 = v["t64"]
                torch.mul(green, _sc(_f32(gw[1]), gi), out=gi)
                t64.copy_(gi).add_(blue, alpha=_f32(gw[2]))
                gi.copy_(t64)
                t64.copy_(gi).add_(red, alpha=_f32(gw[0]))
                gi.copy_(t64)
            else:
                torch.mul(red, _sc(gw[0], gi), out=gi)
                gi.add_(green, alpha=gw[1]).add_(blue, alpha=gw[2])
        for dst, s_ in (v["pad_l"], v["pad_r"]):
            dst.copy_(s_)
        up, left, centre, right, down = v["lap"]
        torch.add(up, left, out=out)
        out.add_(centre, alpha=-4.0).add_(right).add_(down).abs_()
        if wc != 1.0:
            out.pow_(wc)
        have = True
    if ws != 0.0 and c == 3:
        sat, mean = v["sat"], v["mean"]
        if opencv:
            red, green, blue = rgb_i
            d = v["dev"]
            torch.add(blue, green, out=mean).add_(red).mul_(_sc(_f32(1.0 / 3.0), mean))
            torch.sub(blue, mean, out=sat)
            sat.mul_(sat)
            for ch in (green, red):
                sat.addcmul_(torch.sub(ch, mean, out=d), d)
        else:
            d3 = v["d3"]
            torch.mean(xi, dim=1, keepdim=True, out=mean)
            torch.sub(xi, mean, out=d3).square_()
            torch.mean(d3, dim=1, keepdim=True, out=sat)
        sat.clamp_min_(_sc(torch.finfo(sat.dtype).tiny, sat)).sqrt_()  # (see the docstring)
        if ws != 1.0:
            sat.pow_(ws)
        if have:
            last = sat
        else:
            out.copy_(sat)
            have = True
    if we != 0.0:
        d3, e = v["d3"], v["expo"]
        torch.sub(xi, 0.5, out=d3).square_()
        torch.sum(d3, dim=1, keepdim=True, out=e).mul_(-we / (2.0 * sigma * sigma)).exp_()
        if last is not None:
            out.mul_(last)
        if have:
            last = e
        else:
            out.copy_(e)
            have = True
    if not have:
        out.fill_(1.0)
    if last is not None:
        torch.addcmul(_pyr._sc_t(_EPS, out), out, last, out=out)  # the last product and + eps in one op
    else:
        out.add_(_sc(_EPS, out))


def _normalised_rows(
    x: torch.Tensor,
    r0: int,
    r1: int,
    dst: torch.Tensor,
    mask: torch.Tensor | None,
    space: _Workspace,
    space64: _Workspace | None,
    args: tuple,
    levels: bool = True,
) -> torch.Tensor:
    """Weights of rows ``[r0, r1)`` of the frames ``x`` ``(B * N, C, H', W)``, masked (``mask``: those rows,
    ``(B, N, 1 or C, r1 - r0, W)``, or None) and normalised over the N frames, into ``dst``
    ``(B, N, 1, r1 - r0, W)`` (no autograd; reused buffers; reflect-101 beyond the rows of ``x``). Returns the rows
    read, ``(B * N, C, r1 - r0 + 2, W)`` (one halo row each side, in the work dtype), for the caller to use while
    in cache. ``levels``: see :func:`_chunk_weight_into`."""
    wc, ws, we, sigma, gw, opencv = args
    xin = _rows(x, r0, r1)
    if opencv and xin.dtype != space.dtype:  # opencv_levels converts to float32 first
        xin = space.get("in", xin.shape).copy_(xin)
    _chunk_weight_into(xin, dst.flatten(0, 1), space, space64, wc, ws, we, sigma, gw, opencv, levels)
    if mask is not None:
        dst.masked_fill_(~(mask.all(dim=2, keepdim=True) if mask.shape[2] > 1 else mask), 0.0)
    tot = space.get("gp", (dst.shape[0], 1, 1, r1 - r0, dst.shape[-1]))  # the grey's buffer is free by then
    torch.sum(dst, dim=1, keepdim=True, out=tot).clamp_min_(_sc(torch.finfo(space.dtype).tiny, tot))
    dst.div_(tot)
    return xin


def _chunk_rows(b: int, n: int, w: int, device: torch.device) -> int:
    """Rows per chunk of the weight pass (even: rows ``[r0, r1)`` give pyr_down rows ``[r0 / 2, (r1 + 1) // 2)``)."""
    step = max(2, _CHUNK_PIXELS * _pyr._chunk_scale(device) // max(w * b * n, 1))
    return step - step % 2


def _spaces(images: torch.Tensor, wk: torch.dtype, wc: float, opencv: bool):
    space = _Workspace(images.device, wk)
    space64 = None
    if opencv and images.shape[2] == 3 and wc != 0.0 and not _fused_add(images.device):
        space64 = _Workspace(images.device, torch.float64)
    return space, space64


def _weights(
    images: torch.Tensor,
    mask: torch.Tensor | None,
    wc: float,
    ws: float,
    we: float,
    sigma: float,
    gw,
    arithmetic: str = "default",
):
    """Normalised weights ``(B, N, 1, H, W)`` in the work dtype (float32 for ``opencv``); no checks. Without
    autograd chunk by chunk of rows in reused buffers (:func:`_normalised_rows`)."""
    b, n, _, h, w = images.shape
    opencv = arithmetic == "opencv"
    wk = torch.float32 if opencv else _work(images.dtype)
    out = torch.empty(b, n, 1, h, w, dtype=wk, device=images.device)
    if out.numel() == 0:
        return out
    # all frames of all stacks at once, chunk by chunk of rows (few Python calls, cache-sized temporaries)
    x = images.flatten(0, 1)
    step = _chunk_rows(b, n, w, images.device)
    if not (torch.is_grad_enabled() and images.requires_grad):
        space, space64 = _spaces(images, wk, wc, opencv)
        args = (wc, ws, we, sigma, gw, opencv)
        for r0 in range(0, h, step):
            r1 = min(h, r0 + step)
            m = None if mask is None else mask[..., r0:r1, :]
            _normalised_rows(x, r0, r1, out[..., r0:r1, :], m, space, space64, args)
        return out
    flat = out.flatten(0, 1)
    for r0 in range(0, h, step):
        r1 = min(h, r0 + step)
        wt = _chunk_weight(_rows(x, r0, r1).to(wk), wc, ws, we, sigma, gw, opencv)
        flat[:, :, r0:r1] = wt
    if mask is not None:
        m = mask.all(dim=2, keepdim=True) if mask.shape[2] > 1 else mask
        out.masked_fill_(~m, 0.0)
    total = out.sum(dim=1, keepdim=True).clamp_min_(torch.finfo(wk).tiny)
    return out.div_(total) if not out.requires_grad else out / total


#: rows of the previous chunk's weights that the lagged steps of :func:`_fuse_top` still read
_LAG = 4


def _fuse_top(
    images: torch.Tensor,
    mask: torch.Tensor | None,
    wc: float,
    ws: float,
    we: float,
    sigma: float,
    gw,
    arithmetic: str,
):
    """The blend's full-size level in ONE pass over the rows, without autograd: ``(G_1, P_1, L)`` with ``G_1``
    ``(B, N, C, h_1, w_1)`` the frames' pyr_down, ``P_1`` ``(B, N, 1, h_1, w_1)`` the weights' pyr_down and ``L``
    ``(B, C, H, W)`` the whole full-size Laplacian term ``sum_n w_n (x_n - pyr_up(G_1,n))`` (see
    :func:`~torchhdr.fusion.pyramids._blend_ws`, which then only adds the coarser levels). The frames are float32
    (float64 for the default arithmetic: the work dtype), or uint8 codes ``z = 255 x``: each chunk's rows (plus
    two each side) are converted once into a cache-sized float buffer (``z / 255``; for ``opencv`` OpenCV's
    levels ``z * float32(1 / 255)``, which its float conversion then leaves alone) that the reduction, the
    weights and the blend all read, so the stack is read as bytes and never checked or copied whole.

    Chunk by chunk of rows: ``G_1`` rows, the normalised weights, ``sum_n w_n x_n``; then, lagging by a few rows
    (they need rows below the chunk), the ``P_1`` rows and the ``- sum_n w_n up(G_1,n)`` rows. The full-size
    weights never exist: they live in a window of ``_LAG`` + chunk rows (two buffers used in turn), so nothing
    full-size is written but ``L`` (on this memory-bound pass, writing and re-reading a full-size weight map
    costs more than computing it)."""
    b, n, c, h, w = images.shape
    opencv = arithmetic == "opencv"
    codes = images.dtype == torch.uint8
    wk = torch.float32 if codes else images.dtype
    dev = images.device
    x = images.flatten(0, 1)
    step = max(_chunk_rows(b, n, w, dev), _LAG)
    space, space64 = _spaces(images, wk, wc, opencv)
    scale = _sc(_f32(1.0 / 255.0), x, wk) if opencv else _sc(255.0, x, wk)
    # the weights read the frames in place, except OpenCV's levels of float frames (computed into a chunk buffer)
    levels = opencv and not codes
    args = (wc, ws, we, sigma, gw, opencv)
    h1, w1 = (h + 1) // 2, (w + 1) // 2
    g1 = torch.empty(b * n, c, h1, w1, dtype=wk, device=dev)
    g1s = g1.unflatten(0, (b, n))
    p1 = torch.empty(b * n, 1, h1, w1, dtype=wk, device=dev)
    lap = torch.empty(b, c, h, w, dtype=wk, device=dev)
    wins = [torch.empty(b, n, 1, _LAG + step, w, dtype=wk, device=dev) for _ in range(2)]
    pdone = ldone = s_prev = 0
    for i, r0 in enumerate(range(0, h, step)):
        r1 = min(h, r0 + step)
        s = max(0, r0 - _LAG)  # the window holds the weights of rows [s, r1); s is even
        win = wins[i % 2]
        if r0 > 0:
            win[..., : r0 - s, :].copy_(wins[1 - i % 2][..., s - s_prev : r0 - s_prev, :])
        wv = win[..., : r1 - s, :]
        if codes:  # float rows [f0, f1) = [r0 - 2, r1 + 2) within the image; f0 is even
            f0, f1 = max(0, r0 - 2), min(h, r1 + 2)
            xf = space.get("frames", (b * n, c, f1 - f0, w))
            xf.copy_(x[..., f0:f1, :])  # one conversion pass (a mixed-dtype mul would convert into a temporary)
            xf.mul_(scale) if opencv else xf.div_(scale)
        else:
            f0, xf = 0, x
        c0, c1 = r0 // 2, (r1 + 1) // 2  # first G_1: reads rows r0 - 2 .. r1, which the weights then find in cache
        gc = g1.narrow(-2, c0, c1 - c0)
        _down_rows_ws(xf, c0 - f0 // 2, c1 - f0 // 2, gc, space)
        oc = wv[..., r0 - s :, :]
        m = None if mask is None else mask[..., r0:r1, :]
        xin = _normalised_rows(xf, r0 - f0, r1 - f0, oc, m, space, space64, args, levels=levels)
        xi = xin[..., 1 : r1 - r0 + 1, :].unflatten(0, (b, n))  # sum_n w_n x_n while both are in cache
        ac = lap.narrow(-2, r0, r1 - r0)
        torch.mul(xi[:, 0], oc[:, 0], out=ac)
        for k in range(1, n):
            ac.addcmul_(xi[:, k], oc[:, k])
        # P_1 rows whose 5 taps (rows 2j - 2 .. 2j + 2) are in the window: j < (r1 - 1) // 2 (all at the end);
        # in window coordinates (rows from s) the row is j - s / 2 >= 1, so no false top border
        pend = h1 if r1 == h else max(pdone, (r1 - 1) // 2)
        if pend > pdone:
            pc = p1.narrow(-2, pdone, pend - pdone)
            _down_rows_ws(wv.flatten(0, 1), pdone - s // 2, pend - s // 2, pc, space)
            pdone = pend
        # Laplacian rows [2a, 2e) need G_1 rows a - 1 .. e (computed: < c1) and weight rows >= 2a >= s
        lend = h1 if r1 == h else c1 - 1
        if lend > ldone:
            frames = [(g1s[:, k], wv[:, k]) for k in range(n)]
            _pyr._lap_term(lap, frames, ldone, lend, (h, w), space, offset=s)
            ldone = lend
        s_prev = s
    return g1s, p1.unflatten(0, (b, n)), lap


def mertens_weights(
    images: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    contrast: float = 1.0,
    saturation: float = 1.0,
    exposedness: float = 1.0,
    sigma: float = 0.2,
    grey: Grey = "bt601",
    arithmetic: str = "default",
) -> torch.Tensor:
    """Mertens et al. 2007 quality weights, normalised over the frames.

    ``(B, N, C, H, W)[, mask (B, N, 1, H, W)] -> (B, N, 1, H, W)``:
    ``W_n = |Laplacian(grey_n)| ^ contrast * std_c(x_n) ^ saturation * (prod_c exp(-(x_c - 0.5)^2 / (2 sigma^2)))
    ^ exposedness``, then ``w_n = (W_n + eps) / sum_k (W_k + eps)`` with ``eps = 1e-12`` (so flat, grey or clipped
    regions, where every ``W_n`` is 0, get equal weights). An exponent 0 switches its measure off. The Laplacian
    is the 3 x 3 kernel ``[[0, 1, 0], [1, -4, 1], [0, 1, 0]]`` with reflect-101 borders; for ``C = 1`` the grey
    image is the frame and the saturation factor is 1. Where ``mask`` is False the weight is 0 (the others are
    renormalised); a pixel valid in no frame has zero weight in every frame. Masked values are never read: they are
    first replaced by the mean of the frames valid at that pixel, so the contrast of their valid neighbours does
    not see, e.g., the black border a warp leaves (the weights do not depend on masked values at all).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1], ``C`` in (1, 3), RGB order; or uint8 codes
            ``z = 255 x`` (taken as the float32 frames ``z / 255``, for ``opencv`` ``z * float32(1 / 255)``).
        mask: optional bool ``(B, N, 1, H, W)`` (or ``(B, N, C, H, W)``: a pixel counts where all its channels are
            valid), True = valid.
        contrast: exponent ``w_C >= 0`` of the contrast measure.
        saturation: exponent ``w_S >= 0`` of the saturation measure.
        exposedness: exponent ``w_E >= 0`` of the well-exposedness measure.
        sigma: width (> 0) of the well-exposedness Gaussian around 0.5.
        grey: grey conversion for the contrast measure: ``"bt601"`` (0.299, 0.587, 0.114), ``"rec709"``,
            ``"mean"``, ``"opencv"`` (0.114, 0.587, 0.299: what cv2.MergeMertens computes on BGR frames), or three
            weights (R, G, B).
        arithmetic: ``"default"`` (plain float arithmetic in the work dtype) or ``"opencv"``: float32 in
            cv2.MergeMertens' operation order on OpenCV's 8-bit levels (see :func:`opencv_levels`), because where
            a measure vanishes in exact arithmetic (flat regions) OpenCV's weights follow its rounding noise, and
            only the same order reproduces them. 8-bit data only (as cv2.MergeMertens).

    Returns:
        weights ``(B, N, 1, H, W)``, >= 0, summing to 1 over N (0 where no frame is valid); float32 (float64 for
        float64 input with the default arithmetic) on the device of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack (not 5-D float in [0, 1] or uint8, ``C`` not 1 or 3)
            or mask.
        DeviceError: mask on another device.
        ConfigError: negative exponents, ``sigma <= 0``, unknown ``grey`` or ``arithmetic``.

    References:
        T. Mertens, J. Kautz, F. Van Reeth, "Exposure fusion", Pacific Graphics 2007, section 3.1; seed 002
        (section 3.3.2).

    Example:
        >>> w = mertens_weights(torch.rand(2, 3, 3, 16, 16))
        >>> w.shape, bool(torch.allclose(w.sum(dim=1), torch.ones(2, 1, 16, 16)))
        (torch.Size([2, 3, 1, 16, 16]), True)
    """
    check_frames(images)
    _check_channels(images)
    wc, ws, we, sg, gw = _check_args(contrast, saturation, exposedness, sigma, grey, arithmetic)
    if mask is not None:
        check_mask(mask, images.shape)
        check_same_device("images", images, "mask", mask)
        mask = mask.expand(*images.shape[:2], mask.shape[2], *images.shape[3:])
        images = _fill_masked(images, mask, arithmetic)
    if images.dtype == torch.uint8:
        images = _from_codes(images, arithmetic)
    return _weights(images, mask, wc, ws, we, sg, gw, arithmetic)


def fuse_mertens(
    images: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    contrast: float = 1.0,
    saturation: float = 1.0,
    exposedness: float = 1.0,
    sigma: float = 0.2,
    grey: Grey = "bt601",
    levels: int | None = None,
    clip: bool = True,
    arithmetic: str = "default",
) -> torch.Tensor:
    """Exposure fusion (Mertens et al. 2007): a display image blended directly from the exposure stack.

    ``(B, N, C, H, W)[, mask (B, N, 1, H, W)] -> (B, C, H, W)``: :func:`mertens_weights`, then
    :func:`~torchhdr.fusion.laplacian_blend` (Laplacian pyramids of the frames, Gaussian pyramids of the weights,
    any H x W). Paper defaults: exponents (1, 1, 1), sigma 0.2, clipped to [0, 1]. Preset ``opencv``
    (exponents 1, 1, 0, ``grey="opencv"``, ``arithmetic="opencv"``, ``clip=False``) matches
    ``cv2.createMergeMertens().process`` on 8-bit BGR frames (to ~2e-4/255 on real data). Fusing N copies of one
    image returns that image. Works in float32 (float64 stays float64). Without autograd the full-size level is
    ONE pass over cache-sized chunks of rows (weights, both first reductions and the full-size Laplacian term;
    the full-size weights are never stored), then the coarser levels (see
    :func:`~torchhdr.fusion.laplacian_blend`). 8-bit frames can be given as they were read, as uint8 codes
    ``z = 255 x`` (what cv2.MergeMertens is given): they are converted chunk by chunk (never whole, no value
    pass), and the result is bit-identical to that of their float32 frames (``z / 255``; OpenCV's levels
    ``z * float32(1 / 255)`` for ``arithmetic="opencv"``).

    Args:
        images: exposure stack ``(B, N, C, H, W)``, float in [0, 1] or uint8 codes, ``C`` in (1, 3), any frame
            order.
        mask: optional bool ``(B, N, 1, H, W)``, True = valid (e.g. from align.warp); invalid pixels get weight 0
            and are replaced by the mean of the frames valid there before the weights and the pyramids, so the
            result does not depend on their values (otherwise, e.g., a warp's black border would reach the valid
            pixels through the contrast measure and every coarser pyramid level; measured on three warped shaken
            stacks: 25-36% lower mean error against the fusion of the unshaken scene). That costs one float copy
            of the stack when something is masked.
        contrast, saturation, exposedness: exponents (>= 0) of the three quality measures.
        sigma: width of the well-exposedness Gaussian (> 0).
        grey: grey conversion of the contrast measure (see :func:`mertens_weights`).
        levels: pyramid levels (>= 1) including the full size; ``None`` = ``floor(log2(min(H, W))) + 1`` (OpenCV).
        clip: clamp the result to [0, 1] (the blend can overshoot slightly; OpenCV does not clip).
        arithmetic: ``"default"`` or ``"opencv"`` (the weights in cv2.MergeMertens' float32 operation order; see
            :func:`mertens_weights`).

    Returns:
        fused image ``(B, C, H, W)``, dtype (float32 for uint8 codes) and device of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack (not 5-D float in [0, 1] or uint8) or mask.
        DeviceError: mask on another device.
        ConfigError: bad exponents, sigma, grey, levels, clip or arithmetic.

    References:
        T. Mertens, J. Kautz, F. Van Reeth, "Exposure fusion", Pacific Graphics 2007; seed 002 (section 3.3.2).

    Example:
        >>> x = torch.rand(1, 1, 3, 24, 32).expand(1, 3, 3, 24, 32)
        >>> torch.allclose(fuse_mertens(x), x[:, 0], atol=1e-5)
        True
    """
    check_frames(images)
    _check_channels(images)
    wc, ws, we, sg, gw = _check_args(contrast, saturation, exposedness, sigma, grey, arithmetic)
    b, n, _, h, w = images.shape
    if h < 1 or w < 1:
        raise ShapeError(f"images: expected H, W >= 1, got shape {tuple(images.shape)}")
    nl = _resolve_levels(levels, h, w)
    if not isinstance(clip, bool):
        raise ConfigError(f"clip: expected a bool, got {clip!r}")
    if mask is not None:
        check_mask(mask, images.shape)
        check_same_device("images", images, "mask", mask)
        mask = mask.expand(b, n, mask.shape[2], h, w)
        images = _fill_masked(images, mask, arithmetic)
    codes = images.dtype == torch.uint8
    wk = torch.float32 if arithmetic == "opencv" or codes else _work(images.dtype)
    fast = not (torch.is_grad_enabled() and images.requires_grad)
    one_pass = fast and nl > 1 and h * w > _pyr._BATCH_PIXELS and (codes or images.dtype == wk) and b > 0
    if one_pass:
        # the full-size level in one pass with the weights (which are never stored whole), then the rest
        g1, p1, lap = _fuse_top(images, mask, wc, ws, we, sg, gw, arithmetic)
        out = _pyr._blend_ws(images, None, nl, _Workspace(images.device, wk), (g1, p1, lap))
        del g1, p1, lap
    else:
        if codes:
            images = _from_codes(images, arithmetic)
        out = _blend(images, _weights(images, mask, wc, ws, we, sg, gw, arithmetic), nl)
    out = out.to(wk if codes else images.dtype)
    if clip:
        out = out.clamp_(0.0, 1.0) if not out.requires_grad else out.clamp(0.0, 1.0)
    return out


def _module_config(
    contrast: float, saturation: float, exposedness: float, sigma: float, grey: Grey, arithmetic: str
) -> dict:
    """The weight arguments of the fusion modules, checked, in the functions' keyword order (``grey`` weights
    as a list: YAML-friendly)."""
    _check_args(contrast, saturation, exposedness, sigma, grey, arithmetic)
    return {
        "contrast": contrast, "saturation": saturation, "exposedness": exposedness, "sigma": sigma,
        "grey": list(grey) if isinstance(grey, tuple) else grey, "arithmetic": arithmetic,
    }


@register_op(
    "fusion.mertens",
    inputs=("images",),
    outputs=("ldr",),
    function=fuse_mertens,
    optional_inputs=("mask",),
    differentiable=True,
    compilable=False,
    deterministic=True,
    codes=True,
)
class FuseMertens(HDROp):
    """Exposure fusion (Mertens et al. 2007) of a stack into a display image; preset ``opencv`` = cv2.MergeMertens.

    ``(B, N, C, H, W) -> (B, C, H, W)``; see :func:`fuse_mertens` for the arguments.

    Example:
        >>> op = FuseMertens(exposedness=0.0, grey="opencv", clip=False, arithmetic="opencv")
        >>> op(torch.rand(2, 3, 3, 16, 16)).shape
        torch.Size([2, 3, 16, 16])
    """

    def __init__(
        self,
        *,
        contrast: float = 1.0,
        saturation: float = 1.0,
        exposedness: float = 1.0,
        sigma: float = 0.2,
        grey: Grey = "bt601",
        levels: int | None = None,
        clip: bool = True,
        arithmetic: str = "default",
    ) -> None:
        super().__init__()
        cfg = _module_config(contrast, saturation, exposedness, sigma, grey, arithmetic)
        if levels is not None:
            _resolve_levels(levels, 1, 1)
        if not isinstance(clip, bool):
            raise ConfigError(f"clip: expected a bool, got {clip!r}")
        arithmetic = cfg.pop("arithmetic")
        self._store_config(**cfg, levels=levels, clip=clip, arithmetic=arithmetic)

    def forward(self, images: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return fuse_mertens(images, mask, **self.get_config())


@register_op(
    "fusion.mertens_weights",
    inputs=("images",),
    outputs=("weights",),
    function=mertens_weights,
    optional_inputs=("mask",),
    differentiable=True,
    compilable=False,
    deterministic=True,
    codes=True,
)
class MertensWeights(HDROp):
    """Mertens et al. 2007 quality weights of every frame, normalised over the frames, into ``weights``.

    Module form of :func:`mertens_weights`. ``forward(images, mask=None) -> weights (B, N, 1, H, W)``: the
    per-pixel weights :class:`FuseMertens` blends with (before their Gaussian pyramids). ``torchhdr run --save
    weights`` inserts this step (with the ``fusion.mertens`` step's arguments) into a fusion pipeline, to write one
    weight map per frame.

    Example:
        >>> w = MertensWeights(exposedness=0.0)(torch.rand(1, 3, 3, 16, 16))
        >>> w.shape, bool(torch.allclose(w.sum(dim=1), torch.ones(1, 1, 16, 16)))
        (torch.Size([1, 3, 1, 16, 16]), True)
    """

    def __init__(
        self,
        *,
        contrast: float = 1.0,
        saturation: float = 1.0,
        exposedness: float = 1.0,
        sigma: float = 0.2,
        grey: Grey = "bt601",
        arithmetic: str = "default",
    ) -> None:
        super().__init__()
        self._store_config(**_module_config(contrast, saturation, exposedness, sigma, grey, arithmetic))

    def forward(self, images: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return mertens_weights(images, mask, **self.get_config())
