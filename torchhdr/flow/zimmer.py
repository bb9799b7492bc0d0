"""Exposure-invariant variational optical flow (Zimmer, Bruhn & Weickert 2011).

Flow convention (DESIGN.md section 2): the flow ``w = (u, v)`` of a pair is BACKWARD, from the reference (target)
to the source frame: ``target(p) ~ source(p + w(p))``, so ``warp_flow(source, w)`` re-draws the source in the
reference view.

Energy (seed 002, eq. 3.41-3.43) minimised per pair::

    E(w) = sum_p  Psi(theta_x |d_x S(p + w) - d_x T(p)|^2) + Psi(theta_y |d_y S(p + w) - d_y T(p)|^2)
                  + gamma Psi(theta_0 |S~(p + w) - T(p)|^2)
                  + alpha Psi(|grad u|^2 + |grad v|^2)

with ``Psi(s^2) = sqrt(s^2 + epsilon^2)`` (regularised L1), gradient constancy in x and y penalised SEPARATELY (each
invariant to additive brightness changes), the normalisation factors of Zimmer et al. ``theta = 1 / (|grad c|^2 +
zeta^2)`` where ``grad c`` is the spatial gradient of the linearised constraint (for the x term ``(S_xx, S_xy)``,
for brightness ``(S_x, S_y)``), so each term measures the squared distance (in pixels) of the flow to its
constraint line; ``S~`` is the source re-exposed to the target by an intensity mapping function (histogram
specification, :func:`torchhdr.imf.imf_histogram`) when ``normalise`` is on, and the optional brightness term
(``gamma > 0``) uses it. Colour channels enter each data term as a sum inside ``Psi``; clipped (near 0 or 1)
pixels and pixels warped from outside the source carry no data term, so the smoothness term fills them in.

Minimisation: coarse-to-fine warping (pyramid factor ``eta`` in [0.5, 0.95], Gaussian anti-aliasing with
``sigma = 0.6 sqrt(1 / eta^2 - 1)`` before each resize), at each level ``warps`` linearisations around the current
flow (Brox et al. 2004), each with ``fixed_point_iterations`` lagged-diffusivity updates of the robust weights and
``sor_iterations`` red-black SOR sweeps of the resulting linear system in the increment ``dw`` (the 2 x 2 system
of each pixel solved jointly; red and black pixels are tensor masks, so a sweep is a handful of whole-tensor
operations, batched over B; eagerly they run in place on preallocated buffers). ``compile=True`` runs the SOR
sweeps through :func:`torch.compile` (a mutation-free form of the same sweeps; same results within float tolerance;
eager fallback when compilation is unavailable or fails).

Occlusions and motion boundaries (Sun, Roth & Black 2010, "Classic+NL"): with ``nl_median > 1`` the flow is
replaced, after each warp (or, with ``nl_last_warp``, after the last warp of each level), by its weighted non-local
median (:func:`torchhdr.flow.refine.weighted_median_flow`): the weights of the ``nl_median x nl_median`` window
(sample spacing ``nl_dilation`` pixels of the level) fall off with distance (``nl_sigma_space``) and with the colour
difference in the target (``nl_sigma_color``) and, with ``nl_occlusion``, are multiplied by the visibility of the
voting pixel (:func:`torchhdr.flow.refine.flow_visibility`: low where the flow converges, i.e. negative divergence,
or the warped source contradicts the target). A background pixel next to a moving object so takes the flow of
the similar-coloured visible background instead of the object's (the TV halo), and occluded pixels take the flow of
their visible surroundings. Only pixels whose window holds flows differing by more than 0.25 px are filtered.

Large displacements and occlusions (optional, ``select_iterations > 0``): after the solve of each of the
``select_levels`` finest levels, every pixel near a flow discontinuity tries the flows of pixels at the distances
``select_radii`` in 8 directions and keeps the one with the best exposure-invariant census match
(:func:`torchhdr.flow.candidates.select_flow_candidates`, PatchMatch-style propagation), which moves the blurred
motion boundaries of the coarse-to-fine solution back onto the image edges; at the finest level pixels left
without a match (``fill_threshold``, mostly occlusions) take the flow of the most similar-coloured matched pixel
among their nearest matched neighbours in the four axis directions (:func:`torchhdr.flow.candidates.
fill_unmatched`), and ``select_refine`` warps of the solver then restore sub-pixel accuracy (at the finest level
only: at a coarser level the warps of the next level do). Pixels are tested where the flow range of their 17 x 17
window exceeds 3.5 px. The solve before a selection skips the non-local median wherever a later one follows (the
selection re-draws the motion boundaries it would place): with ``select_refine > 0`` the median runs after the
re-solve of the finest level. On the 0.37 MP Middlebury motorcycle pair (2 threads)
``select_iterations=2, fill_threshold=0.1`` takes about 1.9 times the plain solver's time (EPE 1.43 px against
2.74 px); a third round adds about 0.8 s for no measured gain.

Clipping (per channel): a channel value within ``clip`` of 0 or 1 in the target, or in the source at ``p + w(p)``,
or a pixel that maps outside the source, contributes no data term; the mask is eroded by one pixel so that no
derivative straddles a clipping edge. Reliability is computed at full resolution and carried
down the pyramid (a level's pixel counts when more than half of it is reliable).
"""

from __future__ import annotations

import math
import warnings

import torch
import torch.nn.functional as F
from kornia.filters import gaussian_blur2d

from ..align.warp import warp_flow
from ..core.checks import (
    check_float,
    check_frames,
    check_int,
    check_positive,
    check_same_device,
    check_values,
)
from ..core.numerics import codes_to_float
from ..core.errors import ConfigError, ShapeError
from ..core.registry import HDROp, register_op
from ..imf.histogram import apply_imf, imf_histogram
from .candidates import fill_unmatched, select_flow_candidates
from .refine import _window_max, flow_edges, flow_visibility, weighted_median_flow

__all__ = [
    "FlowGradientConstancy",
    "flow_gradient_constancy",
    "flow_pyramid_sizes",
    "flow_to_reference",
]


# --------------------------------------------------------------------------------------------------- arguments


def _check_args(pyramid_factor, min_size, max_levels, warps, fixed_point_iterations, sor_iterations, alpha, gamma,
                epsilon, zeta, omega, presmooth, clip, median, normalise, compile, nl_median, nl_dilation,
                nl_sigma_space, nl_sigma_color, nl_occlusion, nl_last_warp, select_iterations, select_levels,
                select_radii, select_refine, fill_threshold) -> dict:
    eta = check_positive(pyramid_factor, "pyramid_factor")
    if not 0.5 <= eta <= 0.95:
        raise ConfigError(f"pyramid_factor: expected a number in [0.5, 0.95], got {pyramid_factor!r}")
    if max_levels is not None:
        check_int(max_levels, "max_levels", minimum=1)
    _check_bool(normalise, "normalise")
    _check_bool(compile, "compile")
    om = check_positive(omega, "omega")
    if not 0.0 < om < 2.0:
        raise ConfigError(f"omega: expected a number in (0, 2) (SOR over-relaxation), got {omega!r}")
    cl = check_positive(clip, "clip", allow_zero=True)
    if cl >= 0.5:
        raise ConfigError(f"clip: expected a number in [0, 0.5), got {clip!r}")
    return dict(
        pyramid_factor=eta,
        min_size=check_int(min_size, "min_size", minimum=4),
        max_levels=max_levels,
        warps=check_int(warps, "warps", minimum=1),
        fixed_point_iterations=check_int(fixed_point_iterations, "fixed_point_iterations", minimum=1),
        sor_iterations=check_int(sor_iterations, "sor_iterations", minimum=1),
        alpha=check_positive(alpha, "alpha"),
        gamma=check_positive(gamma, "gamma", allow_zero=True),
        epsilon=check_positive(epsilon, "epsilon"),
        zeta=check_positive(zeta, "zeta"),
        omega=om,
        presmooth=check_positive(presmooth, "presmooth", allow_zero=True),
        clip=cl,
        median=_check_median(median),
        normalise=normalise,
        compile=compile,
        nl_median=_check_median(nl_median, "nl_median"),
        nl_dilation=check_int(nl_dilation, "nl_dilation", minimum=1),
        nl_sigma_space=check_positive(nl_sigma_space, "nl_sigma_space"),
        nl_sigma_color=check_positive(nl_sigma_color, "nl_sigma_color"),
        nl_occlusion=_check_bool(nl_occlusion, "nl_occlusion"),
        nl_last_warp=_check_bool(nl_last_warp, "nl_last_warp"),
        select_iterations=check_int(select_iterations, "select_iterations", minimum=0),
        select_levels=check_int(select_levels, "select_levels", minimum=1),
        select_radii=_check_radii(select_radii),
        select_refine=check_int(select_refine, "select_refine", minimum=0),
        fill_threshold=_check_fill(fill_threshold),
    )


def _check_radii(radii: object) -> tuple[int, ...]:
    if not isinstance(radii, (tuple, list)) or not radii:
        raise ConfigError(f"select_radii: expected a non-empty tuple of positive ints, got {radii!r}")
    return tuple(check_int(r, "select_radii", minimum=1) for r in radii)


def _check_fill(value: object) -> float:
    t = check_positive(value, "fill_threshold", allow_zero=True)
    if t >= 1.0:
        raise ConfigError(f"fill_threshold: expected a census cost in [0, 1) (0 = off), got {value!r}")
    return t


def _check_bool(value: object, name: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{name}: expected a bool, got {value!r}")
    return value


def _check_median(median: object, name: str = "median") -> int:
    m = check_int(median, name, minimum=0)
    if m > 1 and m % 2 == 0:
        raise ConfigError(f"{name}: expected 0 (off) or an odd window size, got {median!r}")
    return m


def flow_pyramid_sizes(height: int, width: int, *, pyramid_factor: float = 0.75, min_size: int = 16,
                       max_levels: int | None = None) -> list[tuple[int, int]]:
    """Level sizes of the coarse-to-fine pyramid, finest first: ``(round(H eta^k), round(W eta^k))`` while the
    smaller side stays >= ``min_size`` (the finest level is always kept).

    Example:
        >>> flow_pyramid_sizes(64, 96, pyramid_factor=0.5, min_size=16)
        [(64, 96), (32, 48), (16, 24)]
    """
    sizes = [(int(height), int(width))]
    k = 1
    while max_levels is None or len(sizes) < max_levels:
        h, w = round(height * pyramid_factor**k), round(width * pyramid_factor**k)
        if min(h, w) < min_size or (h, w) == sizes[-1]:
            break
        sizes.append((h, w))
        k += 1
    return sizes


# --------------------------------------------------------------------------------------------------- building blocks


def _blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    if sigma <= 0.0:
        return x
    radius = max(1, int(math.ceil(3.0 * sigma)))
    size = 2 * radius + 1
    if min(x.shape[-2:]) <= radius:  # reflect padding needs pad < size
        return x
    return gaussian_blur2d(x, (size, size), (sigma, sigma), border_type="reflect")


def _pyramid(x: torch.Tensor, sizes: list[tuple[int, int]], eta: float) -> list[torch.Tensor]:
    """Cascade: blur with sigma = 0.6 sqrt(1/eta^2 - 1) (scaled to the actual ratio), then bilinear resize."""
    levels = [x]
    for h, w in sizes[1:]:
        prev = levels[-1]
        ratio = min(h / prev.shape[-2], w / prev.shape[-1])
        sigma = 0.6 * math.sqrt(max(1.0 / ratio**2 - 1.0, 0.0)) if ratio < 1 else 0.0
        levels.append(F.interpolate(_blur(prev, sigma), size=(h, w), mode="bilinear", align_corners=False))
    return levels


def _dx(x: torch.Tensor) -> torch.Tensor:
    """5-point central difference [1, -8, 0, 8, -1] / 12 along W (replicated borders)."""
    if x.shape[-1] < 2:
        return torch.zeros_like(x)
    p = F.pad(x, (2, 2, 0, 0), mode="replicate")
    return (p[..., :-4] - p[..., 4:] + 8.0 * (p[..., 3:-1] - p[..., 1:-3])) / 12.0


def _dy(x: torch.Tensor) -> torch.Tensor:
    if x.shape[-2] < 2:
        return torch.zeros_like(x)
    p = F.pad(x, (0, 0, 2, 2), mode="replicate")
    return (p[..., :-4, :] - p[..., 4:, :] + 8.0 * (p[..., 3:-1, :] - p[..., 1:-3, :])) / 12.0


def _derivatives(x: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """First derivatives ``(x_x, x_y)`` of a ``(B, C, H, W)`` image."""
    return _dx(x), _dy(x)


def _terms(ws: torch.Tensor, t_deriv: tuple[torch.Tensor, ...], t: torch.Tensor, valid: torch.Tensor, zeta: float,
           gamma: float) -> list[list[torch.Tensor]]:
    """Normalised motion tensors of the linearised data terms, summed over channels.

    ``ws``: warped source, ``t``: target with its first derivatives ``t_deriv``. Returns a list of
    (J11, J12, J22, J13, J23, J33), each ``(B, 1, H, W)``, for the x-gradient, y-gradient and (if ``gamma > 0``)
    brightness constraints ``c = r + a du + b dv``: ``J = theta [a^2, a b, b^2, a r, b r, r^2]``.
    """
    z2 = zeta * zeta
    sx, sy = _derivatives(ws)
    tx, ty = t_deriv
    gx, gy = 0.5 * (sx + tx), 0.5 * (sy + ty)  # averaged first derivatives (linearisation point)
    gxx, gyy = _dx(gx), _dy(gy)
    gxy = 0.5 * (_dy(gx) + _dx(gy))  # one mixed derivative for both gradient constraints
    constraints = [(sx - tx, gxx, gxy), (sy - ty, gxy, gyy)]
    if gamma > 0:
        constraints.append((ws - t, gx, gy))
    out = []
    for r, a, b in constraints:
        theta = valid / (a * a + b * b + z2)
        ta, tb = theta * a, theta * b
        out.append([(ta * a).sum(1, keepdim=True), (ta * b).sum(1, keepdim=True), (tb * b).sum(1, keepdim=True),
                    (ta * r).sum(1, keepdim=True), (tb * r).sum(1, keepdim=True),
                    (theta * r * r).sum(1, keepdim=True)])
    return out


def _neighbour_weights(u: torch.Tensor, alpha: float, eps2: float) -> tuple[torch.Tensor, ...]:
    """Lagged diffusivities alpha Psi'(|grad u|^2 + |grad v|^2) on the four links of each pixel (0 at borders).

    ``u``: ``(B, 2, H, W)`` total flow. Returns (east, west, south, north) ``(B, 1, H, W)`` link weights.
    """
    fx = F.pad(u[..., :, 1:] - u[..., :, :-1], (0, 1, 0, 0))
    fy = F.pad(u[..., 1:, :] - u[..., :-1, :], (0, 0, 0, 1))
    psi = alpha / torch.sqrt((fx * fx + fy * fy).sum(1, keepdim=True) + eps2)
    link_x = 0.5 * (psi[..., :, 1:] + psi[..., :, :-1])  # (B, 1, H, W-1): between x and x + 1
    link_y = 0.5 * (psi[..., 1:, :] + psi[..., :-1, :])
    east = F.pad(link_x, (0, 1, 0, 0))
    west = F.pad(link_x, (1, 0, 0, 0))
    south = F.pad(link_y, (0, 0, 0, 1))
    north = F.pad(link_y, (0, 0, 1, 0))
    return east, west, south, north


def _nsum(x: torch.Tensor, e: torch.Tensor, w: torch.Tensor, s: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    p = F.pad(x, (1, 1, 1, 1))
    return e * p[..., 1:-1, 2:] + w * p[..., 1:-1, :-2] + s * p[..., 2:, 1:-1] + n * p[..., :-2, 1:-1]


def _sor(d: torch.Tensor, rhs: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor, e: torch.Tensor,
         w: torch.Tensor, s: torch.Tensor, n: torch.Tensor, red: torch.Tensor, omega: float,
         iterations: int) -> torch.Tensor:
    """Red-black SOR sweeps of ``(J + L) d = rhs + N d`` with the per-pixel 2 x 2 inverse ``[[a, b], [b, c]]``.

    ``d``, ``rhs``: ``(B, 2, H, W)``; weights ``(B, 1, H, W)``; ``red``: ``(1, 1, H, W)`` bool checkerboard.
    Works in place on preallocated buffers (a zero-bordered copy of ``d`` whose interior is updated), so a sweep
    allocates nothing; returns the new ``d`` (the input is not modified).
    """
    bsz, _, h, wd = d.shape
    dp = torch.zeros(bsz, 2, h + 2, wd + 2, dtype=d.dtype, device=d.device)
    x = dp[..., 1:-1, 1:-1]
    x.copy_(d)
    q = torch.empty_like(d)
    new = torch.empty_like(d)
    relax = [omega * red.to(d.dtype), omega * (~red).to(d.dtype)]
    east, west, south, north = dp[..., 1:-1, 2:], dp[..., 1:-1, :-2], dp[..., 2:, 1:-1], dp[..., :-2, 1:-1]
    qu, qv = q[:, :1], q[:, 1:]
    nu, nv = new[:, :1], new[:, 1:]
    for _ in range(iterations):
        for m in relax:
            torch.mul(e, east, out=q)
            q.addcmul_(w, west).addcmul_(s, south).addcmul_(n, north).add_(rhs)
            torch.mul(a, qu, out=nu)
            nu.addcmul_(b, qv)
            torch.mul(b, qu, out=nv)
            nv.addcmul_(c, qv)
            x.add_(new.sub_(x).mul_(m))
    return x.clone()


def _sor_functional(d: torch.Tensor, rhs: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor,
                    e: torch.Tensor, w: torch.Tensor, s: torch.Tensor, n: torch.Tensor, red: torch.Tensor,
                    omega: float, iterations: int) -> torch.Tensor:
    """The same sweeps as :func:`_sor` written without mutation (the form ``torch.compile`` fuses best)."""
    black = ~red
    for _ in range(iterations):
        for colour in (red, black):
            q = rhs + _nsum(d, e, w, s, n)
            qu, qv = q[:, :1], q[:, 1:]
            new = torch.cat([a * qu + b * qv, b * qu + c * qv], dim=1)
            d = torch.where(colour, d + omega * (new - d), d)
    return d


_COMPILED: dict[str, object] = {}


def _sor_runner(use_compile: bool):
    """The SOR solver: eager, or through ``torch.compile`` (built once, dynamic shapes so that the pyramid levels
    share one graph). Compilation errors (no compiler, unsupported backend) fall back to eager with a warning."""
    if not use_compile:
        return _sor
    if "sor" not in _COMPILED:
        try:
            _COMPILED["sor"] = torch.compile(_sor_functional, dynamic=True)
        except Exception as exc:  # noqa: BLE001  # pragma: no cover - depends on the installation
            warnings.warn(f"flow: torch.compile unavailable ({exc}); running the SOR solver eagerly", stacklevel=3)
            _COMPILED["sor"] = _sor
    compiled = _COMPILED["sor"]
    if compiled is _sor:
        return _sor

    def run(*args):
        try:
            return compiled(*args)
        except Exception as exc:  # noqa: BLE001  # pragma: no cover - depends on the installation
            warnings.warn(f"flow: torch.compile failed ({type(exc).__name__}: {exc}); running the SOR solver "
                          "eagerly from now on", stacklevel=2)
            _COMPILED["sor"] = _sor
            return _sor(*args)

    return run


def _solve_level(src: torch.Tensor, tgt: torch.Tensor, rel_s: torch.Tensor, rel_t: torch.Tensor,
                 flow: torch.Tensor, cfg: dict, runner) -> torch.Tensor:
    """All warps of one pyramid level; ``src``/``tgt``: ``(B, C, h, w)``, ``rel_*``: reliability in [0, 1]."""
    c, (h, w) = tgt.shape[1], tgt.shape[-2:]
    eps2 = cfg["epsilon"] ** 2
    ys = torch.arange(h, device=tgt.device).reshape(h, 1)
    xs = torch.arange(w, device=tgt.device).reshape(1, w)
    red = ((ys + xs) % 2 == 0).reshape(1, 1, h, w)
    weights_t = [1.0, 1.0, cfg["gamma"]]
    t_deriv = _derivatives(tgt)
    for k_warp in range(cfg["warps"]):
        warped, inside = warp_flow(torch.cat([src, rel_s], dim=1), flow)
        ws, wrel = warped[:, :c], warped[:, c:]
        valid = ((rel_t > 0.5) & (wrel > 0.5) & inside).to(tgt.dtype)
        # erode (3 x 3 minimum, separable exact window maxima): no constraint across a clipping edge
        valid = -_window_max(_window_max(-valid, 3, -1), 3, -2)
        terms = _terms(ws, t_deriv, tgt, valid, cfg["zeta"], cfg["gamma"])
        d = torch.zeros_like(flow)
        for _ in range(cfg["fixed_point_iterations"]):
            du, dv = d[:, :1], d[:, 1:]
            j11 = j12 = j22 = j13 = j23 = 0.0
            for k, (t11, t12, t22, t13, t23, t33) in enumerate(terms):
                r2 = (t11 * du * du + 2.0 * t12 * du * dv + t22 * dv * dv + 2.0 * (t13 * du + t23 * dv) + t33)
                psi = weights_t[k] / torch.sqrt(r2.clamp(min=0.0) + eps2)
                j11, j12, j22 = j11 + psi * t11, j12 + psi * t12, j22 + psi * t22
                j13, j23 = j13 + psi * t13, j23 + psi * t23
            e, wt, s, n = _neighbour_weights(flow + d, cfg["alpha"], eps2)
            wsum = e + wt + s + n
            m11, m22 = j11 + wsum, j22 + wsum
            det = (m11 * m22 - j12 * j12).clamp(min=torch.finfo(tgt.dtype).tiny)
            ia, ib, ic = m22 / det, -j12 / det, m11 / det
            # constant part of the right-hand side: diffusion of the current flow minus the data residual
            rhs = _nsum(flow, e, wt, s, n) - wsum * flow - torch.cat([j13, j23], dim=1)
            d = runner(d, rhs, ia, ib, ic, e, wt, s, n, red, cfg["omega"], cfg["sor_iterations"])
        flow = flow + d
        if cfg["median"] > 1:
            flow = _median(flow, cfg["median"])
        if cfg["nl_median"] > 1 and (k_warp == cfg["warps"] - 1 or not cfg["nl_last_warp"]):
            flow = _nl_median(src, tgt, flow, cfg)
    return flow


#: a pixel is median-filtered when the flows in its window differ by more than this (pixels of the level)
_NL_THRESHOLD = 0.25


def _nl_median(src: torch.Tensor, tgt: torch.Tensor, flow: torch.Tensor, cfg: dict) -> torch.Tensor:
    """Weighted non-local median of the flow (Sun et al. 2010) on the pixels whose window holds differing flows."""
    size, dil = cfg["nl_median"], cfg["nl_dilation"]
    vis = None
    if cfg["nl_occlusion"]:
        ws, _ = warp_flow(src, flow)
        vis = flow_visibility(flow, (ws - tgt).abs().mean(1, keepdim=True))
    select = flow_edges(flow, dil * (size - 1) + 1, _NL_THRESHOLD)
    return weighted_median_flow(flow, tgt, size=size, dilation=dil, sigma_space=cfg["nl_sigma_space"],
                                sigma_color=cfg["nl_sigma_color"], visibility=vis, select=select)


# the census of the selection and the fill: the 8-pixel sparse census at distance 2 (a third of the descriptor work
# of the full 5 x 5 census; on the Middlebury motorcycle pair EPE 1.417 px against 1.450 px with the full one)
_SELECT_CENSUS = {"census_radius": 2, "census_step": 2}
# pixels tested by the selection: flow range above 3.5 px in their 17 x 17 window (on the motorcycle pair, with
# select_iterations=2: EPE 1.435 px in 3.4 s; 2.5 px: 1.403 px in 4.3 s, a third more tested pixels)
_SELECT_THRESHOLD = 3.5


def _pre_selection(cfg: dict, fine: bool) -> dict:
    """The solver settings of a level before its candidate selection: no non-local median where a later one
    follows, since the selection re-draws the motion boundaries the median would place. The selection levels are
    the finest ones, so a later median is that of the finest level's re-solve (``select_refine > 0``); without a
    re-solve the finest level keeps its own. (Motorcycle pair, ``select_iterations=3``, 2.5 px test threshold:
    EPE 1.413 px against 1.440 px with the medians, 0.8 s less.)"""
    if cfg["nl_median"] > 1 and (not fine or cfg["select_refine"] > 0):
        return dict(cfg, nl_median=0)
    return cfg


def _select_and_fill(src_sharp: torch.Tensor, tgt_sharp: torch.Tensor, level: torch.Tensor, c: int,
                     flow: torch.Tensor, cfg: dict, runner) -> torch.Tensor:
    """Candidate selection; at the finest level also the fill of unmatched pixels and ``select_refine`` more warps
    of the level (at a coarser level the warps of the next finer level restore sub-pixel accuracy: re-solving there
    too costs ~1 s on the 0.37 MP motorcycle pair for 0.02 px of EPE). ``level``: the pyramid level (source,
    target, reliabilities concatenated)."""
    fine = level.shape[-2:] == tgt_sharp.shape[-2:]
    src, tgt = (src_sharp, tgt_sharp) if fine else (level[:, :c], level[:, c : 2 * c])
    flow = select_flow_candidates(flow, src, tgt, radii=cfg["select_radii"], iterations=cfg["select_iterations"],
                                  threshold=_SELECT_THRESHOLD, **_SELECT_CENSUS)
    if fine and cfg["fill_threshold"] > 0:
        flow = fill_unmatched(flow, src, tgt, threshold=cfg["fill_threshold"], **_SELECT_CENSUS)
    if fine and cfg["select_refine"] > 0:  # coarser levels: the next level's warps refine the selection
        flow = _solve_level(level[:, :c], level[:, c : 2 * c], level[:, 2 * c : 3 * c], level[:, 3 * c :], flow,
                            dict(cfg, warps=cfg["select_refine"]), runner)
    return flow


def _median(flow: torch.Tensor, size: int) -> torch.Tensor:
    """``size x size`` median filter of each flow component (replicated borders)."""
    b, c, h, w = flow.shape
    r = size // 2
    p = F.pad(flow.reshape(b * c, 1, h, w), (r, r, r, r), mode="replicate")
    patches = F.unfold(p, size)  # (BC, size^2, HW)
    return patches.median(dim=1).values.reshape(b, c, h, w)


def _grey_reliability(x: torch.Tensor, clip: float) -> torch.Tensor:
    return ((x >= clip) & (x <= 1.0 - clip)).to(x.dtype) if clip > 0 else torch.ones_like(x)


# --------------------------------------------------------------------------------------------------- public API


def flow_gradient_constancy(
    source: torch.Tensor,
    target: torch.Tensor,
    *,
    pyramid_factor: float = 0.75,
    min_size: int = 16,
    max_levels: int | None = None,
    warps: int = 3,
    fixed_point_iterations: int = 2,
    sor_iterations: int = 6,
    alpha: float = 2.0,
    gamma: float = 0.0,
    epsilon: float = 0.001,
    zeta: float = 0.002,
    omega: float = 1.8,
    presmooth: float = 0.5,
    clip: float = 0.01,
    median: int = 0,
    normalise: bool = True,
    compile: bool = False,
    nl_median: int = 5,
    nl_dilation: int = 2,
    nl_sigma_space: float = 4.0,
    nl_sigma_color: float = 0.025,
    nl_occlusion: bool = True,
    nl_last_warp: bool = True,
    select_iterations: int = 0,
    select_levels: int = 4,
    select_radii: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 96),
    select_refine: int = 1,
    fill_threshold: float = 0.0,
) -> torch.Tensor:
    """Exposure-invariant dense optical flow from the target (reference) to the source (Zimmer et al. 2011).

    ``(B, C, H, W), (B, C, H, W) -> (B, 2, H, W)``: the backward flow ``w = (dx, dy)`` in pixels with
    ``target(p) ~ source(p + w(p))``, i.e. ``warp_flow(source, w)`` aligns the source with the target. The two
    frames may differ in exposure: the data term is gradient constancy with Zimmer's normalisation (x and y terms
    penalised separately), optionally plus brightness constancy of the source re-exposed to the target by its
    histogram-specification IMF; TV smoothness fills clipped regions (see the module docstring for the energy and
    the solver). Batched over B; deterministic; all iteration counts are fixed Python ints.

    Args:
        source: frame to be warped, ``(B, C, H, W)`` LDR values in [0, 1].
        target: reference frame, same shape.
        pyramid_factor: ``eta`` in [0.5, 0.95], size ratio of consecutive pyramid levels.
        min_size: smallest side (pixels) of the coarsest level (>= 4).
        max_levels: optional cap on the number of levels (None = down to ``min_size``).
        warps: linearisations (warps of the source) per level.
        fixed_point_iterations: lagged-diffusivity updates of the robust weights per warp.
        sor_iterations: red-black SOR sweeps per fixed-point iteration.
        alpha: smoothness weight (> 0); data terms are in squared pixels, so alpha is unit-free.
        gamma: weight of the brightness-constancy term (0 = gradient constancy only).
        epsilon: regularisation of ``Psi(s^2) = sqrt(s^2 + epsilon^2)`` (Zimmer: 0.001).
        zeta: normalisation constant of ``theta = 1 / (|grad c|^2 + zeta^2)`` in units of [0, 1] intensities per pixel.
        omega: SOR relaxation in (0, 2).
        presmooth: Gaussian sigma (pixels) applied to both frames before the pyramid (0 = off).
        clip: values within ``clip`` of 0 or 1 are treated as clipped (no data term there); 0 = off.
        median: odd window of a median filter applied to the flow after each warp (Sun et al. 2010); 0 = off.
        normalise: re-expose the source to the target by histogram specification first (for ``gamma``; gradients
            of the re-exposed source also match better under non-linear responses).
        compile: run the SOR sweeps through ``torch.compile`` (falls back to eager if unavailable).
        nl_median: window (samples per side, odd) of the weighted non-local median of Sun et al. 2010 applied to the
            flow inside the solver (0 = off); see the module docstring.
        nl_dilation: spacing (pixels of the level, >= 1) of the median's window samples: the window spans
            ``nl_dilation (nl_median - 1) + 1`` pixels of every level.
        nl_sigma_space: spatial sigma (pixels) of the median weights.
        nl_sigma_color: colour sigma of the median weights (target intensities in [0, 1]).
        nl_occlusion: multiply the median weights by the visibility of the voting pixels (flow divergence and
            warping residual, Sun et al. 2010 eq. 9), so that occluded pixels do not vote.
        nl_last_warp: apply the median only after the last warp of each level (about three times cheaper than
            after every warp, as in Sun et al.; after every warp is slightly more accurate).
        select_iterations: rounds of discrete candidate selection (:func:`torchhdr.flow.candidates.
            select_flow_candidates`: pixels near flow discontinuities try the flows of pixels at ``select_radii``
            in 8 directions and keep the best census match) after the solve of each of the ``select_levels``
            finest levels; 0 = off (default); 2 with ``fill_threshold=0.1`` is the accurate mode (about twice
            the run time of the plain solver).
        select_levels: number of the finest pyramid levels where candidate selection runs (>= 1).
        select_radii: candidate distances (pixels of the level, positive ints).
        select_refine: warps of the variational solver re-run on the finest level after its selection and fill
            (0 = none); after the selection at a coarser level the next level's warps refine the flow.
        fill_threshold: at the finest level, after the selection, pixels whose aggregated census cost exceeds
            this (in [0, 1); 0 = off) take the flow of the nearest matched pixel left, right, above or below that
            is most similar in colour (:func:`torchhdr.flow.candidates.fill_unmatched`: occlusions); needs
            ``select_iterations > 0``.

    Returns:
        flow ``(B, 2, H, W)``, dtype and device of ``target``.

    Raises:
        ShapeError: shapes differ or are not ``(B, C, H, W)``.
        DTypeError / ValueRangeError: non-float input or values outside [0, 1].
        DeviceError: frames on different devices.
        ConfigError: bad argument.

    References:
        H. Zimmer, A. Bruhn and J. Weickert, "Freehand HDR imaging of moving scenes with simultaneous resolution
        enhancement", Computer Graphics Forum (Eurographics) 30(2), 2011; seed 002 section 3.4.3.1 (eq. 3.41-3.43);
        H. Zimmer, A. Bruhn and J. Weickert, "Optic flow in harmony", IJCV 93(3), 2011 (constraint normalisation);
        T. Brox, A. Bruhn, N. Papenberg and J. Weickert, "High accuracy optical flow estimation based on a theory
        for warping", ECCV 2004 (warping, lagged diffusivity);
        D. Sun, S. Roth and M. J. Black, "Secrets of optical flow estimation and their principles", CVPR 2010
        (weighted non-local median, occlusion-aware weights).

    Example:
        >>> import torch.nn.functional as F
        >>> from torchhdr.flow import warp_flow
        >>> noise = torch.rand(1, 1, 12, 12, generator=torch.Generator().manual_seed(0))
        >>> src = (F.interpolate(noise, size=(48, 48), mode="bicubic").clamp(0, 1) * 255).round() / 255
        >>> truth = torch.zeros(1, 2, 48, 48); truth[:, 0] = 1.5  # target(p) = source(p + (1.5, 0))
        >>> tgt = warp_flow(src * 0.5, truth)[0]  # shifted and one stop darker
        >>> flow = flow_gradient_constancy(src, tgt)
        >>> flow.shape, round(float(flow[0, 0, 8:40, 8:40].mean()), 1), round(float(flow[0, 1, 8:40, 8:40].abs().mean()), 1)
        (torch.Size([1, 2, 48, 48]), 1.5, 0.0)
    """
    cfg = _check_args(pyramid_factor, min_size, max_levels, warps, fixed_point_iterations, sor_iterations, alpha,
                      gamma, epsilon, zeta, omega, presmooth, clip, median, normalise, compile, nl_median, nl_dilation,
                      nl_sigma_space, nl_sigma_color, nl_occlusion, nl_last_warp,
                      select_iterations, select_levels, select_radii, select_refine, fill_threshold)
    for name, x in (("source", source), ("target", target)):
        check_float(x, name)
        if x.dim() != 4:
            raise ShapeError(f"{name}: expected a 4-D tensor (B, C, H, W), got shape {tuple(x.shape)}")
    if source.shape != target.shape:
        raise ShapeError(f"source, target: expected one shape (B, C, H, W), got {tuple(source.shape)} and "
                         f"{tuple(target.shape)}")
    check_same_device("target", target, "source", source)
    check_values(source, "source", 0.0, 1.0)
    check_values(target, "target", 0.0, 1.0)
    return _flow_pairs(source, target, cfg)


def _flow_pairs(source: torch.Tensor, target: torch.Tensor, cfg: dict) -> torch.Tensor:
    b, c, h, w = target.shape
    if b == 0 or h * w == 0:
        return torch.zeros(b, 2, h, w, dtype=target.dtype, device=target.device)
    work = torch.float64 if target.dtype == torch.float64 else torch.float32
    src, tgt = source.to(work), target.to(work)
    rel_s, rel_t = _grey_reliability(src, cfg["clip"]), _grey_reliability(tgt, cfg["clip"])
    if cfg["normalise"]:
        stack = torch.stack([tgt, src], dim=1)
        tau = imf_histogram(stack, reference=0)
        src = apply_imf(tau, stack)[:, 1]
    src_sharp, tgt_sharp = src, tgt
    src, tgt = _blur(src, cfg["presmooth"]), _blur(tgt, cfg["presmooth"])
    sizes = flow_pyramid_sizes(h, w, pyramid_factor=cfg["pyramid_factor"], min_size=cfg["min_size"],
                               max_levels=cfg["max_levels"])
    pyr = _pyramid(torch.cat([src, tgt, rel_s, rel_t], dim=1), sizes, cfg["pyramid_factor"])
    runner = _sor_runner(cfg["compile"])
    flow = None
    for level in reversed(pyr):
        lh, lw = level.shape[-2:]
        if flow is None:
            flow = torch.zeros(b, 2, lh, lw, dtype=work, device=target.device)
        else:
            ph, pw = flow.shape[-2:]
            flow = F.interpolate(flow, size=(lh, lw), mode="bilinear", align_corners=False)
            flow = flow * torch.tensor([lw / pw, lh / ph], dtype=work, device=flow.device).reshape(1, 2, 1, 1)
        select = cfg["select_iterations"] > 0 and (lh, lw) in sizes[: cfg["select_levels"]]
        flow = _solve_level(level[:, :c], level[:, c : 2 * c], level[:, 2 * c : 3 * c], level[:, 3 * c :], flow,
                            _pre_selection(cfg, (lh, lw) == (h, w)) if select else cfg, runner)
        if select:
            flow = _select_and_fill(src_sharp, tgt_sharp, level, c, flow, cfg, runner)
    return flow.to(target.dtype)


def flow_to_reference(
    images: torch.Tensor,
    *,
    reference: int | None = None,
    pyramid_factor: float = 0.75,
    min_size: int = 16,
    max_levels: int | None = None,
    warps: int = 3,
    fixed_point_iterations: int = 2,
    sor_iterations: int = 6,
    alpha: float = 2.0,
    gamma: float = 0.0,
    epsilon: float = 0.001,
    zeta: float = 0.002,
    omega: float = 1.8,
    presmooth: float = 0.5,
    clip: float = 0.01,
    median: int = 0,
    normalise: bool = True,
    compile: bool = False,
    nl_median: int = 5,
    nl_dilation: int = 2,
    nl_sigma_space: float = 4.0,
    nl_sigma_color: float = 0.025,
    nl_occlusion: bool = True,
    nl_last_warp: bool = True,
    select_iterations: int = 0,
    select_levels: int = 4,
    select_radii: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 96),
    select_refine: int = 1,
    fill_threshold: float = 0.0,
) -> torch.Tensor:
    """Flow of every frame of a stack to the reference frame (:func:`flow_gradient_constancy` per pair).

    ``(B, N, C, H, W) -> (B, N, 2, H, W)``: ``reference_frame(p) ~ images[:, n](p + flow[:, n](p))``, so
    ``warp_flow(images, flow)`` aligns every frame with the reference; ``flow[:, reference]`` is zero. All
    ``B (N - 1)`` pairs are solved in one batch.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``).
        reference: index of the reference frame (negative counts from the end); None = middle frame ``N // 2``.
        pyramid_factor, min_size, max_levels, warps, fixed_point_iterations, sor_iterations, alpha, gamma, epsilon,
            zeta, omega, presmooth, clip, median, normalise, compile, nl_median, nl_dilation, nl_sigma_space,
            nl_sigma_color, nl_occlusion, nl_last_warp,
            select_iterations, select_levels, select_radii, select_refine, fill_threshold: as
            :func:`flow_gradient_constancy`.

    Returns:
        flow ``(B, N, 2, H, W)``, dtype and device of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack. ConfigError: bad argument or reference.

    Example:
        >>> stack = torch.rand(1, 3, 1, 24, 24, generator=torch.Generator().manual_seed(0))
        >>> flow_to_reference(stack, warps=1, sor_iterations=2).shape
        torch.Size([1, 3, 2, 24, 24])
    """
    cfg = _check_args(pyramid_factor, min_size, max_levels, warps, fixed_point_iterations, sor_iterations, alpha,
                      gamma, epsilon, zeta, omega, presmooth, clip, median, normalise, compile, nl_median, nl_dilation,
                      nl_sigma_space, nl_sigma_color, nl_occlusion, nl_last_warp,
                      select_iterations, select_levels, select_radii, select_refine, fill_threshold)
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n, c, h, w = images.shape
    ref = _resolve_reference(reference, n)
    out = torch.zeros(b, n, 2, h, w, dtype=images.dtype, device=images.device)
    others = [k for k in range(n) if k != ref]
    if not others or b == 0:
        return out
    src = images[:, others].reshape(b * len(others), c, h, w)
    tgt = images[:, ref : ref + 1].expand(b, len(others), c, h, w).reshape(b * len(others), c, h, w)
    flows = _flow_pairs(src, tgt, cfg).reshape(b, len(others), 2, h, w)
    out[:, others] = flows
    return out


def _resolve_reference(reference: object, frames: int) -> int:
    if reference is None:
        return frames // 2
    return check_int(reference, "reference", minimum=-frames, maximum=frames - 1) % frames


@register_op(
    "flow.gradient_constancy",
    inputs=("images",),
    outputs=("flow",),
    function=flow_to_reference,
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class FlowGradientConstancy(HDROp):
    """Exposure-invariant optical flow of every frame to the reference (Zimmer et al. 2011).

    ``forward(images (B, N, C, H, W)) -> flow (B, N, 2, H, W)``, backward flows for ``align.warp``
    (``transform: flow``). Arguments as :func:`flow_to_reference`.

    Example:
        >>> op = FlowGradientConstancy(warps=1, sor_iterations=2)
        >>> op(torch.rand(1, 2, 1, 20, 20)).shape
        torch.Size([1, 2, 2, 20, 20])
    """

    def __init__(
        self,
        *,
        reference: int | None = None,
        pyramid_factor: float = 0.75,
        min_size: int = 16,
        max_levels: int | None = None,
        warps: int = 3,
        fixed_point_iterations: int = 2,
        sor_iterations: int = 6,
        alpha: float = 2.0,
        gamma: float = 0.0,
        epsilon: float = 0.001,
        zeta: float = 0.002,
        omega: float = 1.8,
        presmooth: float = 0.5,
        clip: float = 0.01,
        median: int = 0,
        normalise: bool = True,
        compile: bool = False,
        nl_median: int = 5,
        nl_dilation: int = 2,
        nl_sigma_space: float = 4.0,
        nl_sigma_color: float = 0.025,
        nl_occlusion: bool = True,
        nl_last_warp: bool = True,
        select_iterations: int = 0,
        select_levels: int = 4,
        select_radii: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 96),
        select_refine: int = 1,
        fill_threshold: float = 0.0,
    ) -> None:
        super().__init__()
        if reference is not None:
            check_int(reference, "reference")
        _check_args(pyramid_factor, min_size, max_levels, warps, fixed_point_iterations, sor_iterations, alpha,
                    gamma, epsilon, zeta, omega, presmooth, clip, median, normalise, compile, nl_median, nl_dilation,
                    nl_sigma_space, nl_sigma_color, nl_occlusion, nl_last_warp,
                    select_iterations, select_levels, select_radii, select_refine, fill_threshold)
        self._store_config(reference=reference, pyramid_factor=pyramid_factor, min_size=min_size,
                           max_levels=max_levels, warps=warps, fixed_point_iterations=fixed_point_iterations,
                           sor_iterations=sor_iterations, alpha=alpha, gamma=gamma, epsilon=epsilon, zeta=zeta,
                           omega=omega, presmooth=presmooth, clip=clip, median=median, normalise=normalise,
                           compile=compile, nl_median=nl_median, nl_dilation=nl_dilation,
                           nl_sigma_space=nl_sigma_space, nl_sigma_color=nl_sigma_color, nl_occlusion=nl_occlusion,
                           nl_last_warp=nl_last_warp, select_iterations=select_iterations,
                           select_levels=select_levels, select_radii=select_radii,
                           select_refine=select_refine, fill_threshold=fill_threshold)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return flow_to_reference(images, **self.get_config())
