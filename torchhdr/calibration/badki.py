"""Robust radiometric calibration for dynamic scenes by Badki, Kalantari & Sen (ICCP 2015, seed 001).

Combines intensity mapping functions (IMFs: no pixel correspondences, so moving objects and small misalignments do
little harm) with the rank-minimisation framework of Lee et al. (2013) (:mod:`torchhdr.calibration.rank`):

1. frames sorted by exposure; for each pair of consecutive exposures ``(j, j + 1)`` the forward IMF
   ``tau_{j -> j+1}`` and the inverse IMF ``tau_{j+1 -> j}``, by the robust joint-histogram / RANSAC / histogram
   specification IMF of :func:`torchhdr.imf.imf_robust` (``imf="robust"``, default) or plain histogram
   specification (:func:`torchhdr.imf.imf_histogram`, ``imf="histogram"``);
2. overlapping groups of ``m`` consecutive exposures, one *forward* observation matrix per group
   ``D_i = [d_0 | d_1 | ... | d_{m-1}]`` with ``d_0`` the levels present in frame ``i`` and
   ``d_{k+1} = tau_{i+k -> i+k+1}(d_k)``, and one *inverse* matrix from the levels of frame ``i + m - 1`` mapped
   down by the inverse IMFs (the discretisation of one direction is non-uniform where the other is fine); rows with
   any entry outside ``[low, high]`` (under- or over-exposed) are dropped (seed 001 eq. 5-6);
3. the degree-6 polynomial ``g`` minimising the summed second condition numbers of all ``g(D_i)`` and
   ``g(D_i^I)`` by Levenberg-Marquardt, a monotonicity penalty and one round of outlier rejection (seed 001 eq. 6,
   section 3.1.1; :func:`~torchhdr.calibration.rank.solve_rank`);
4. the exponential ambiguity ``g -> g^gamma``: with exposure times, ``gamma`` by least squares on
   ``g(d_{k+1})^gamma = (t_{k+1} / t_k) g(d_k)^gamma`` (eq. 7); without them, ``g(alpha)^gamma = beta`` per channel
   (eq. 8's constraint, ``alpha = 0.5``, ``beta = 0.2``): pseudo exposure ratios then follow from the curve with
   :func:`~torchhdr.calibration.exposure.estimate_exposure_ratios`.

Group size: Badki et al. take ``m`` as large as keeps at least 20 quantisation levels in every forward matrix
(``group_size=None``). On seed 001's synthetic protocol (5 exposures a stop apart, DoRF curves) pairs (``m = 2``)
were more accurate; that is the default (see :func:`calibrate_badki`).
"""

from __future__ import annotations

import math

import torch

from ..core.checks import (
    check_choice,
    check_exposure,
    check_frames,
    check_int,
    check_positive,
    check_same_device,
)
from ..core.numerics import codes_to_float
from ..core.errors import ConfigError, ShapeError, ValueRangeError
from ..core.registry import HDROp, register_op
from .rank import check_number, check_window, finish_rank_response, reject_outliers, resolve_ambiguity, solve_rank

__all__ = ["BADKI_IMFS", "CalibrateBadki", "badki_observations", "calibrate_badki"]

#: IMF estimators usable by :func:`calibrate_badki`
BADKI_IMFS = ("robust", "histogram")

_F64 = torch.float64


def _pair_imfs(images: torch.Tensor, imf: str, levels: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward / inverse IMFs of consecutive frames (frames already sorted): two ``(B, N - 1, C, L)`` float64."""
    from ..imf import imf_histogram

    n = images.shape[1]
    fwd, inv = [], []
    for j in range(n - 1):
        pair = images[:, j : j + 2]
        if imf == "robust":
            from ..imf.robust import imf_robust

            gen = torch.Generator(device=images.device).manual_seed(seed + j)
            f = imf_robust(pair, reference=1, levels=levels, generator=gen)[:, 0]
            gen = torch.Generator(device=images.device).manual_seed(seed + 1000 + j)
            i = imf_robust(pair, reference=0, levels=levels, generator=gen)[:, 1]
        else:
            f = imf_histogram(pair, reference=1, levels=levels)[:, 0]
            i = imf_histogram(pair, reference=0, levels=levels)[:, 1]
        fwd.append(f.to(_F64))
        inv.append(i.to(_F64))
    return torch.stack(fwd, 1), torch.stack(inv, 1)


def _interp(lut: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Piecewise-linear LUT lookup: lut (..., L), x (..., K) in [0, 1] -> (..., K)."""
    n_lev = lut.shape[-1]
    pos = x.clamp(0.0, 1.0) * (n_lev - 1)
    i0 = pos.floor().clamp(max=n_lev - 2).long()
    frac = pos - i0.to(pos.dtype)
    v0 = torch.gather(lut, -1, i0)
    v1 = torch.gather(lut, -1, i0 + 1)
    return v0 + frac * (v1 - v0)


def badki_observations(
    fwd: torch.Tensor,
    inv: torch.Tensor,
    present: torch.Tensor,
    *,
    group_size: int,
    low: float,
    high: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward and inverse observation matrices of overlapping groups of ``m`` frames (seed 001 eq. 5-6).

    ``fwd, inv (R, N - 1, L), present (R, N, L) -> obs (R, 2 G, L, m), weights (R, 2 G, L)`` with
    ``G = N - m + 1`` groups. ``fwd[:, j]`` maps levels of frame ``j`` to frame ``j + 1`` (frames sorted by
    exposure), ``inv[:, j]`` levels of frame ``j + 1`` to frame ``j``; ``present[:, n, l]``: level ``l`` occurs in
    frame ``n``. Columns are in ascending exposure in both kinds of matrix; a row has weight 1 when its start level
    is present and every entry lies in ``[low, high]``.
    """
    r, n, n_lev = present.shape
    m = group_size
    z = torch.linspace(0.0, 1.0, n_lev, dtype=_F64, device=fwd.device).expand(r, n_lev)
    mats, wts = [], []
    for s in range(n - m + 1):
        cols = [z]
        for k in range(m - 1):
            cols.append(_interp(fwd[:, s + k], cols[-1]))
        d = torch.stack(cols, -1)  # (R, L, m)
        mats.append(d)
        wts.append(present[:, s] & ((d >= low) & (d <= high)).all(-1))
        cols = [z]
        for k in range(m - 1):
            cols.append(_interp(inv[:, s + m - 2 - k], cols[-1]))
        d = torch.stack(cols[::-1], -1)
        mats.append(d)
        wts.append(present[:, s + m - 1] & ((d >= low) & (d <= high)).all(-1))
    return torch.stack(mats, 1), torch.stack(wts, 1).to(_F64)


def _check_args(imf, group_size, degree, iterations, monotonicity, min_levels, low, high, outlier_rounds, alpha,
                beta, seed, levels) -> None:
    check_choice(imf, "imf", BADKI_IMFS)
    if group_size is not None:
        check_int(group_size, "group_size", minimum=2)
    check_int(degree, "degree", minimum=2)
    check_int(iterations, "iterations", minimum=1)
    check_positive(monotonicity, "monotonicity", allow_zero=True)
    check_int(min_levels, "min_levels", minimum=2)
    check_int(outlier_rounds, "outlier_rounds", minimum=0)
    check_int(seed, "seed", minimum=0)
    check_int(levels, "levels", minimum=3)
    check_window(low, high)
    check_number(alpha, "alpha")
    check_number(beta, "beta")
    if not 0.0 < alpha < 1.0 or not 0.0 < beta < 1.0:
        raise ConfigError(f"alpha, beta: expected both in (0, 1), got alpha={alpha!r}, beta={beta!r}")


def calibrate_badki(
    images: torch.Tensor,
    exposure: torch.Tensor | None = None,
    *,
    imf: str = "robust",
    group_size: int | None = 2,
    degree: int = 6,
    iterations: int = 50,
    monotonicity: float = 1.0,
    min_levels: int = 20,
    low: float = 0.02,
    high: float = 0.98,
    outlier_rounds: int = 1,
    alpha: float = 0.5,
    beta: float = 0.2,
    seed: int = 0,
    levels: int = 256,
) -> torch.Tensor:
    """Inverse camera response of stacks of dynamic scenes (Badki et al. 2015): IMFs + rank minimisation.

    ``(B, N, C, H, W)[, (B, N)] -> (B, C, L)``, per stack and channel; see the module docstring for the steps.
    With ``exposure`` the curve is normalised to ``g(z_mid) = 1`` like the other calibrators; without it the
    exponential ambiguity is fixed by ``g(alpha) = beta`` (seed 001 eq. 8) and the curve is returned normalised the
    same way (then only its shape up to ``g -> g^gamma`` comes from the data; get pseudo exposure ratios with
    :func:`~torchhdr.calibration.exposure.estimate_exposure_ratios` ``(images, response)``).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``),
            ``N >= 2``; frames need not be aligned pixel for pixel
            (IMFs read histograms), but a global camera motion should be removed first (the robust IMF reads a joint
            histogram).
        exposure: optional exposure times ``(B, N)`` (relative values allowed), positive and distinct; frames are
            sorted by them. Without them the frames must be in order of increasing exposure.
        imf: ``"robust"`` (Badki et al.'s RANSAC IMF, :func:`torchhdr.imf.imf_robust`) or ``"histogram"``
            (Grossberg & Nayar's histogram specification).
        group_size: frames per observation matrix ``m >= 2`` (clipped to ``N``); ``None``: the paper's rule, the
            largest ``m`` whose forward matrices all keep ``min_levels`` rows (measured on seed 001's static
            protocol, 20 DoRF curves, median RMSE at noise 0 / 0.01 with histogram IMFs: see the tests and the
            closing note; pairs were best there).
        degree: polynomial degree ``n`` (6 in the paper).
        iterations: Levenberg-Marquardt iterations per solve.
        monotonicity: weight of the negative-slope penalty.
        min_levels: fewest valid rows of a matrix under the paper's group-size rule; matrices with fewer than 3
            valid rows are ignored.
        low, high: a value counts as well exposed in ``[low, high]``.
        outlier_rounds: rounds of rejecting rows far from the rank-one fit and re-solving.
        alpha, beta: the constraint ``g(alpha) = beta`` used without exposure times.
        seed: seed of the robust IMF's RANSAC (deterministic results).
        levels: LUT size ``L`` (>= 3; 256 for 8-bit data).

    Returns:
        inverse response LUT ``(B, C, L)``, non-decreasing, dtype and device of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack (``N < 2``, non-float, outside [0, 1]); a stack /
            channel whose observation matrices have fewer than 3 valid rows in all (nothing to calibrate on).
        ExposureError: bad exposure times. DeviceError: exposure on another device. ConfigError: bad arguments.

    References:
        A. Badki, N. K. Kalantari, P. Sen, "Robust Radiometric Calibration for Dynamic Scenes in the Wild",
        ICCP 2015 (seed 001), eq. 5-8, section 3.2. J.-Y. Lee et al., "Radiometric Calibration by Rank
        Minimization", IEEE TPAMI 35(1), 2013.

    Example:
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2.5, 0, 4096).reshape(1, 1, 1, 64, 64)
        >>> stack = (scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).pow(1 / 2.2)
        >>> lut = calibrate_badki(stack, t, imf="histogram", iterations=20)
        >>> lut.shape, bool((lut.diff(dim=-1) >= 0).all())
        (torch.Size([1, 1, 256]), True)
    """
    _check_args(imf, group_size, degree, iterations, monotonicity, min_levels, low, high, outlier_rounds, alpha,
                beta, seed, levels)
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n, c = images.shape[:3]
    if n < 2:
        raise ShapeError(f"images: expected at least 2 exposures (N >= 2) to calibrate, got shape {tuple(images.shape)}")
    if exposure is not None:
        check_exposure(exposure, b, n, distinct=True)
        check_same_device("images", images, "exposure", exposure)
    if b * c == 0:
        return images.new_zeros(b, c, levels)
    from ..imf import level_histograms

    if exposure is not None:
        t, order = exposure.to(_F64).sort(dim=1)
        if bool((order != torch.arange(n, device=order.device)).any()):
            images = torch.gather(images, 1, order.reshape(b, n, 1, 1, 1).expand_as(images))
        log_t = t.log()
    else:
        log_t = None
    fwd, inv = _pair_imfs(images, imf, levels, seed)  # (B, N-1, C, L)
    present = level_histograms(images, levels=levels) > 0  # (B, N, C, L)
    r = b * c
    fwd = fwd.permute(0, 2, 1, 3).reshape(r, n - 1, levels)
    inv = inv.permute(0, 2, 1, 3).reshape(r, n - 1, levels)
    present = present.permute(0, 2, 1, 3).reshape(r, n, levels)
    if group_size is None:  # the paper's rule: largest m with >= min_levels rows in every forward matrix
        m_of = torch.full((r,), 2, dtype=torch.long, device=images.device)
        for m in range(3, n + 1):
            obs, w = badki_observations(fwd, inv, present, group_size=m, low=low, high=high)
            ok = (w[:, 0::2].sum(-1) >= min_levels).all(-1)
            m_of = torch.where(ok, torch.full_like(m_of, m), m_of)
    else:
        m_of = torch.full((r,), min(group_size, n), dtype=torch.long, device=images.device)
    coeffs = torch.zeros(r, degree - 1, dtype=_F64, device=images.device)
    gamma = torch.ones(r, dtype=_F64, device=images.device)
    for m in sorted(set(m_of.tolist())):
        idx = (m_of == m).nonzero().flatten()
        obs, w = badki_observations(fwd[idx], inv[idx], present[idx], group_size=m, low=low, high=high)
        w = w * (w.sum(-1, keepdim=True) >= 3).to(_F64)  # a matrix needs a few rows to say anything
        if bool((w.sum((-1, -2)) == 0).any()):
            bad = sorted({(int(i) // c, int(i) % c) for i in idx[w.sum((-1, -2)) == 0].tolist()})
            raise ValueRangeError(
                f"images: expected consecutive exposures to share levels inside [{low}, {high}] (IMF observation "
                f"matrices with >= 3 rows), got none for (stack, channel) {bad}; frames all saturated or black?"
            )
        cf = solve_rank(obs, w, degree=degree, iterations=iterations, monotonicity=monotonicity)
        for _ in range(outlier_rounds):
            w = reject_outliers(obs, w, cf)
            cf = solve_rank(obs, w, degree=degree, iterations=iterations, monotonicity=monotonicity, init=cf)
        coeffs[idx] = cf
        if log_t is not None:
            lt = log_t.repeat_interleave(c, dim=0)[idx]  # (R', N)
            lo, hi = obs[..., :-1], obs[..., 1:]  # (R', 2G, L, m-1)
            groups = n - m + 1
            step = torch.stack([lt[:, s + 1 : s + m] - lt[:, s : s + m - 1] for s in range(groups)], 1)  # (R', G, m-1)
            lk = step.repeat_interleave(2, dim=1).unsqueeze(2).expand_as(lo)
            wp = w.unsqueeze(-1).expand_as(lo)
            gamma[idx] = resolve_ambiguity(cf, lo.flatten(1), hi.flatten(1), lk.flatten(1), wp.flatten(1))
    if log_t is None:
        from .rank import rank_polynomial

        ga = rank_polynomial(coeffs, torch.full((r, 1), float(alpha), dtype=_F64, device=images.device))[:, 0]
        ok = (ga > 0) & (ga < 1)
        gamma = torch.where(ok, math.log(beta) / ga.clamp(1e-12, 1 - 1e-12).log(), torch.ones_like(ga))
    return finish_rank_response(coeffs, gamma, (b, c), levels=levels, dtype=images.dtype)


@register_op(
    "calibration.badki",
    inputs=("images",),
    outputs=("response",),
    function=calibrate_badki,
    optional_inputs=("exposure",),
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class CalibrateBadki(HDROp):
    """Badki et al. (2015) calibration for dynamic scenes: robust IMFs + rank minimisation -> inverse response.

    ``(B, N, C, H, W)[, (B, N)] -> (B, C, L)``; see :func:`calibrate_badki` for the arguments.

    Example:
        >>> op = CalibrateBadki(imf="histogram", iterations=10)
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2.5, 0, 4096).reshape(1, 1, 1, 64, 64)
        >>> op((scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).sqrt(), t).shape
        torch.Size([1, 1, 256])
    """

    def __init__(
        self,
        *,
        imf: str = "robust",
        group_size: int | None = 2,
        degree: int = 6,
        iterations: int = 50,
        monotonicity: float = 1.0,
        min_levels: int = 20,
        low: float = 0.02,
        high: float = 0.98,
        outlier_rounds: int = 1,
        alpha: float = 0.5,
        beta: float = 0.2,
        seed: int = 0,
        levels: int = 256,
    ) -> None:
        super().__init__()
        _check_args(imf, group_size, degree, iterations, monotonicity, min_levels, low, high, outlier_rounds, alpha,
                    beta, seed, levels)
        self._store_config(
            imf=imf,
            group_size=group_size,
            degree=degree,
            iterations=iterations,
            monotonicity=float(monotonicity),
            min_levels=min_levels,
            low=float(low),
            high=float(high),
            outlier_rounds=outlier_rounds,
            alpha=float(alpha),
            beta=float(beta),
            seed=seed,
            levels=levels,
        )

    def forward(self, images: torch.Tensor, exposure: torch.Tensor | None = None) -> torch.Tensor:
        return calibrate_badki(images, exposure, **self.get_config())
