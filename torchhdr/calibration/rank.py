"""Radiometric calibration by rank minimisation (Lee et al. 2013) and the rank solver shared with Badki et al. (2015).

Idea (seed 002 eq. 3.9-3.10, seed 001 section 3.1): stack observations of the same scene points in different
exposures as the columns of an *observation matrix* ``D`` (one row per scene point or intensity level, one column
per exposure). With the correct inverse response ``g``, the columns of ``g(D)`` (element-wise) are irradiances that
differ only by the exposure ratios, so ``g(D)`` has rank one. Lee et al. find ``g`` by minimising the rank,
relaxed to the *second condition number* ``sigma_2 / sigma_1`` of ``g(D)``, plus a penalty on negative slopes::

    g* = argmin_g  sum_i sigma_2(g(D_i)) / sigma_1(g(D_i))  +  lambda * sum_z max(0, -g'(z))^2

The inverse response is the degree-``n`` polynomial of Badki et al. (seed 001, section 3.1.1) with ``g(0) = 0`` and
``g(1) = 1`` built in and ``n - 1`` free coefficients::

    g(z) = z + z (z - 1) sum_{i=0}^{n-2} c_i z^i

The objective is solved by Levenberg-Marquardt (a central finite-difference Jacobian: the model has only ``n - 1``
parameters), batched over every stack and channel; rows far from the rank-one fit are rejected and the fit is
repeated (Lee et al.'s outlier rejection). The rank is invariant to the *exponential ambiguity* ``g -> g^gamma``:
with known exposure ratios ``gamma`` follows from ``g(d_{j+1})^gamma = k_j g(d_j)^gamma`` (seed 001 eq. 7), without
them from the constraint ``g(alpha) = beta`` (seed 001 eq. 8, ``alpha = 0.5``, ``beta = 0.2``).

Public pieces: :func:`rank_polynomial`, :func:`second_condition_number`, :func:`solve_rank` (the solver on any set
of observation matrices), :func:`resolve_ambiguity` and :func:`calibrate_lee` / :class:`CalibrateLee` (pixel
correspondences from a grid of samples; needs aligned, mostly static frames). :mod:`torchhdr.calibration.badki`
builds the matrices from intensity mapping functions instead.
"""

from __future__ import annotations

import math

import torch

from ..core.checks import (
    check_exposure,
    check_frames,
    check_int,
    check_positive,
    check_same_device,
)
from ..core.numerics import codes_to_float
from ..core.errors import ConfigError, ShapeError, ValueRangeError
from ..core.registry import HDROp, register_op
from .models import project_monotone
from .sampling import gather_samples, sample_grid

__all__ = [
    "CalibrateLee",
    "calibrate_lee",
    "finish_rank_response",
    "rank_polynomial",
    "rank_polynomial_slope",
    "resolve_ambiguity",
    "second_condition_number",
    "solve_rank",
]

_F64 = torch.float64


# ----------------------------------------------------------------------------------------------------------------
# model and objective


def rank_polynomial(coeffs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """Badki et al.'s constrained polynomial inverse response ``g(z) = z + z (z - 1) sum_i c_i z^i``.

    ``(..., P), (..., M) -> (..., M)`` (leading dims broadcast): degree ``P + 1``, ``g(0) = 0`` and ``g(1) = 1`` for
    any coefficients. Differentiable.

    Args:
        coeffs: free coefficients ``c_0 .. c_{P-1}`` (``P = degree - 1 >= 0``).
        z: values in [0, 1].

    Returns:
        ``g(z)``, broadcast shape, dtype of the inputs.

    References:
        A. Badki, N. K. Kalantari, P. Sen, "Robust Radiometric Calibration for Dynamic Scenes in the Wild",
        ICCP 2015 (seed 001), section 3.1.1.

    Example:
        >>> rank_polynomial(torch.tensor([[0.5]]), torch.tensor([[0.0, 0.5, 1.0]])).tolist()
        [[0.0, 0.375, 1.0]]
    """
    s = torch.zeros_like(z)
    for i in range(coeffs.shape[-1] - 1, -1, -1):  # Horner over the (few) coefficients
        s = s * z + coeffs[..., i : i + 1]
    return z + z * (z - 1.0) * s


def rank_polynomial_slope(coeffs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """Derivative ``g'(z)`` of :func:`rank_polynomial`; ``(..., P), (..., M) -> (..., M)``.

    Example:
        >>> rank_polynomial_slope(torch.tensor([[0.0]]), torch.tensor([[0.3]])).tolist()
        [[1.0]]
    """
    s = torch.zeros_like(z)
    ds = torch.zeros_like(z)
    for i in range(coeffs.shape[-1] - 1, -1, -1):
        ds = ds * z + s
        s = s * z + coeffs[..., i : i + 1]
    return 1.0 + (2.0 * z - 1.0) * s + z * (z - 1.0) * ds


def second_condition_number(matrix: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """``sigma_2 / sigma_1`` of (row-weighted) matrices: the rank-one relaxation of Lee et al. (2013).

    ``(..., K, m)[, (..., K)] -> (...)``: from the eigenvalues of the ``m x m`` Gram matrix ``D^T W D`` (cheap for
    the few columns of an observation matrix). 0 for an exactly rank-one matrix, at most 1. A matrix without rows
    (all weights 0) gives 0.

    Args:
        matrix: ``(..., K, m)`` with ``m >= 2``.
        weights: optional non-negative row weights ``(..., K)``.

    Returns:
        ``(...)`` second condition numbers, dtype of ``matrix``.

    Example:
        >>> d = torch.tensor([[1.0, 2.0], [2.0, 4.0], [3.0, 6.0]])
        >>> float(second_condition_number(d)) < 1e-6
        True
    """
    w = matrix if weights is None else matrix * weights.unsqueeze(-1)
    gram = w.transpose(-1, -2) @ matrix
    ev = torch.linalg.eigvalsh(gram)  # ascending
    top = ev[..., -1]
    ok = top > torch.finfo(matrix.dtype).tiny
    ratio = ev[..., -2].clamp_min(0.0) / torch.where(ok, top, torch.ones_like(top))
    return torch.where(ok, ratio.sqrt(), torch.zeros_like(top))


# ----------------------------------------------------------------------------------------------------------------
# Levenberg-Marquardt solver


def _poly_basis(z: torch.Tensor, p: int) -> torch.Tensor:
    """``(..., E) -> (..., E, P)``: the columns ``z (z - 1) z^i`` of :func:`rank_polynomial`, so that
    ``g(z) = z + basis @ c`` (the solver evaluates g as one matmul per iteration)."""
    return (z * (z - 1.0)).unsqueeze(-1) * z.unsqueeze(-1) ** torch.arange(p, dtype=z.dtype, device=z.device)


def _residuals(
    coeffs: torch.Tensor, obs_shape: tuple[int, ...], basis: torch.Tensor, flat: torch.Tensor,
    weights: torch.Tensor, grid_basis: torch.Tensor, monotonicity: float
) -> torch.Tensor:
    """coeffs (R, S, P); obs (R, G, K, m) given as flat (R, E) and basis (R, E, P); weights (R, G, K);
    grid_basis (T, P, 2) (slope basis) -> residuals (R, S, G + T)."""
    r, s, _ = coeffs.shape
    _, g, k, m = obs_shape
    vals = flat.unsqueeze(1) + torch.einsum("rep,rsp->rse", basis, coeffs)  # (R, S, E)
    kappa = second_condition_number(vals.reshape(r, s, g, k, m), weights.unsqueeze(1))  # (R, S, G)
    slope = 1.0 + torch.einsum("tp,rsp->rst", grid_basis, coeffs)
    mono = monotonicity * torch.relu(-slope)
    return torch.cat([kappa, mono], dim=-1)


def solve_rank(
    obs: torch.Tensor,
    weights: torch.Tensor,
    *,
    degree: int = 6,
    iterations: int = 50,
    monotonicity: float = 1.0,
    init: torch.Tensor | None = None,
) -> torch.Tensor:
    """Minimise the summed second condition numbers of ``g(D_i)`` over the polynomial ``g`` by Levenberg-Marquardt.

    ``(R, G, K, m), (R, G, K) -> (R, degree - 1)``: ``R`` independent problems (stacks x channels), each with ``G``
    observation matrices of up to ``K`` rows (row weights 0 mark padding / rejected rows) and ``m`` columns. Residuals:
    ``sigma_2 / sigma_1`` of each matrix and ``monotonicity * max(0, -g'(z))`` on 64 levels. The Jacobian is taken
    by central differences (``degree - 1`` parameters), the damping adapts per problem (accept: /3, reject: x4), and a
    step is kept only where it lowers the cost, so the cost never increases. Runs in float64.

    Args:
        obs: observation values in [0, 1].
        weights: non-negative row weights.
        degree: polynomial degree ``n >= 2`` (6 in Badki et al.).
        iterations: LM iterations (>= 1).
        monotonicity: weight of the negative-slope penalty (>= 0).
        init: optional start coefficients ``(R, degree - 1)``; default ``g(z) = z``.

    Returns:
        free coefficients ``(R, degree - 1)`` of :func:`rank_polynomial` (float64).

    Example:
        >>> z = torch.linspace(0.05, 0.45, 30, dtype=torch.float64)
        >>> obs = torch.stack([z, (2 * z ** 2.2) ** (1 / 2.2)], -1).reshape(1, 1, 30, 2)
        >>> c = solve_rank(obs, torch.ones(1, 1, 30, dtype=torch.float64), degree=4)
        >>> c.shape
        torch.Size([1, 3])
    """
    degree = check_int(degree, "degree", minimum=2)
    iterations = check_int(iterations, "iterations", minimum=1)
    monotonicity = check_positive(monotonicity, "monotonicity", allow_zero=True)
    obs = obs.to(_F64)
    weights = weights.to(_F64)
    r = obs.shape[0]
    p = degree - 1
    dev = obs.device
    grid = torch.linspace(0.0, 1.0, 64, dtype=_F64, device=dev)
    c = torch.zeros(r, p, dtype=_F64, device=dev) if init is None else init.to(_F64).clone()
    if r == 0:
        return c
    flat = obs.reshape(r, -1)
    basis = _poly_basis(flat, p)  # (R, E, P)
    eye_p = torch.eye(p, dtype=_F64, device=dev)
    grid_basis = rank_polynomial_slope(eye_p.unsqueeze(1), grid.expand(p, 1, 64)).squeeze(1).t() - 1.0  # (T, P)

    def residuals(cf: torch.Tensor) -> torch.Tensor:
        return _residuals(cf, tuple(obs.shape), basis, flat, weights, grid_basis, monotonicity)
    h = 1e-6
    eye = torch.eye(p, dtype=_F64, device=dev)
    probes = torch.cat([eye * h, -eye * h], dim=0)  # (2P, P)

    def cost_of(res: torch.Tensor) -> torch.Tensor:
        return res.square().sum(-1)

    res0 = residuals(c.unsqueeze(1))[:, 0]  # (R, E)
    cost = cost_of(res0)
    mu = torch.full((r,), 1e-3, dtype=_F64, device=dev)
    for _ in range(iterations):
        pts = c.unsqueeze(1) + probes.unsqueeze(0)  # (R, 2P, P)
        rp = residuals(pts)
        jac = ((rp[:, :p] - rp[:, p:]) / (2 * h)).transpose(1, 2)  # (R, E, P)
        jtj = jac.transpose(1, 2) @ jac
        grad = (jac.transpose(1, 2) @ res0.unsqueeze(-1)).squeeze(-1)
        damp = mu.reshape(r, 1, 1) * (torch.diag_embed(jtj.diagonal(dim1=1, dim2=2)) + 1e-9 * eye)
        step = -torch.linalg.solve(jtj + damp, grad.unsqueeze(-1)).squeeze(-1)
        step = torch.where(torch.isfinite(step), step, torch.zeros_like(step))
        trial = c + step
        res_t = residuals(trial.unsqueeze(1))[:, 0]
        cost_t = cost_of(res_t)
        better = cost_t < cost
        c = torch.where(better.unsqueeze(-1), trial, c)
        res0 = torch.where(better.unsqueeze(-1), res_t, res0)
        cost = torch.where(better, cost_t, cost)
        mu = torch.where(better, mu / 3.0, mu * 4.0).clamp(1e-12, 1e12)
    return c


def reject_outliers(obs: torch.Tensor, weights: torch.Tensor, coeffs: torch.Tensor, *, k: float = 3.0) -> torch.Tensor:
    """Row weights with the rows far from the rank-one fit of ``g(D)`` set to 0 (Lee et al.'s outlier rejection).

    ``(R, G, K, m), (R, G, K), (R, P) -> (R, G, K)``: for each matrix, the relative distance of each row of ``g(D)``
    to its projection on the dominant right singular vector; rows above ``median + k * 1.4826 * MAD`` of the
    matrix's active rows are rejected.
    """
    r, g, kk, m = obs.shape
    vals = rank_polynomial(coeffs.to(_F64).reshape(r, 1, -1), obs.to(_F64).reshape(r, 1, -1)).reshape(r, g, kk, m)
    wv = vals * weights.unsqueeze(-1)
    gram = wv.transpose(-1, -2) @ vals
    _, vec = torch.linalg.eigh(gram)
    v = vec[..., -1]  # (R, G, m) dominant right singular vector
    proj = (vals @ v.unsqueeze(-1)) * v.unsqueeze(-2)
    err = (vals - proj).norm(dim=-1) / vals.norm(dim=-1).clamp_min(1e-12)  # (R, G, K)
    active = weights > 0
    big = torch.full_like(err, float("inf"))
    e_sorted = torch.where(active, err, big).sort(dim=-1).values
    cnt = active.sum(-1)  # (R, G)
    mid = ((cnt - 1).clamp_min(0) // 2).unsqueeze(-1)
    med = e_sorted.gather(-1, mid)
    dev = torch.where(active, (err - med).abs(), big).sort(dim=-1).values.gather(-1, mid)
    keep = err <= med + k * 1.4826 * dev + 1e-12
    return torch.where(active & keep, weights, torch.zeros_like(weights))


# ----------------------------------------------------------------------------------------------------------------
# exponential ambiguity


def resolve_ambiguity(
    coeffs: torch.Tensor,
    pairs_lo: torch.Tensor,
    pairs_hi: torch.Tensor,
    log_ratio: torch.Tensor,
    weights: torch.Tensor,
    *,
    iterations: int = 10,
) -> torch.Tensor:
    """Exponent ``gamma`` of ``g -> g^gamma`` fixed by known exposure ratios (seed 001 eq. 7).

    ``(R, P), (R, Q), (R, Q), (R, Q), (R, Q) -> (R,)``: ``Q`` value pairs ``(lo, hi)`` of the same scene point in a
    shorter and a longer exposure whose ratio ``k = exp(log_ratio)`` is known. Minimises
    ``sum w (g(hi)^gamma - k g(lo)^gamma)^2`` by Gauss-Newton in ``gamma``, started from the closed-form log-domain
    solution ``gamma = sum w a log k / sum w a^2`` with ``a = log g(hi) - log g(lo)``. Pairs with ``g <= 0`` are
    ignored. Returns float64.
    """
    c = coeffs.to(_F64)
    ghi = rank_polynomial(c, pairs_hi.to(_F64))
    glo = rank_polynomial(c, pairs_lo.to(_F64))
    tiny = 1e-6
    w = weights.to(_F64) * ((ghi > tiny) & (glo > tiny)).to(_F64)
    lhi = ghi.clamp_min(tiny).log()
    llo = glo.clamp_min(tiny).log()
    lk = log_ratio.to(_F64)
    a = lhi - llo
    den = (w * a * a).sum(-1)
    gamma = torch.where(den > 0, (w * a * lk).sum(-1) / den.clamp_min(1e-300), torch.ones_like(den))
    gamma = gamma.clamp(0.05, 20.0)
    k = lk.exp()
    for _ in range(iterations):  # Gauss-Newton on the linear-domain residual of eq. 7
        g = gamma.unsqueeze(-1)
        ph, pl = (g * lhi).exp(), (g * llo).exp()
        res = ph - k * pl
        jac = lhi * ph - k * llo * pl
        num = (w * jac * res).sum(-1)
        den = (w * jac * jac).sum(-1)
        step = torch.where(den > 0, num / den.clamp_min(1e-300), torch.zeros_like(den))
        gamma = (gamma - step).clamp(0.05, 20.0)
    return gamma


def finish_rank_response(
    coeffs: torch.Tensor, gamma: torch.Tensor, shape: tuple[int, int], *, levels: int, dtype: torch.dtype
) -> torch.Tensor:
    """Sample ``g^gamma`` on ``levels`` levels, project monotone, normalise ``g(z_mid) = 1``; ``(R, P), (R,) -> (B, C, L)``."""
    b, c = shape
    z = torch.linspace(0.0, 1.0, levels, dtype=_F64, device=coeffs.device)
    g = rank_polynomial(coeffs.to(_F64), z.expand(coeffs.shape[0], levels)).clamp(0.0, 1.0)
    g = g.pow(gamma.to(_F64).unsqueeze(-1))
    lut = project_monotone(g.reshape(b, c, levels))
    mid = levels // 2
    ref = lut[..., mid : mid + 1]
    if bool((ref <= 1e-12).any()):
        raise ValueRangeError(
            f"images: expected a recovered response > 0 at the mid level {mid} of {levels} (to normalise "
            f"g(z_mid) = 1), got g(z_mid) = 0 in some stack/channel; the data do not constrain the curve"
        )
    return (lut / ref).to(dtype)


# ----------------------------------------------------------------------------------------------------------------
# Lee et al. 2013: pixel correspondences


def check_number(value: object, name: str) -> None:
    """A finite real number (not a bool), else ConfigError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name}: expected a number in [0, 1], got {value!r}")


def check_window(low: object, high: object) -> None:
    """The well-exposed window ``0 <= low < high <= 1`` of the rank calibrators, else ConfigError."""
    check_number(low, "low")
    check_number(high, "high")
    if not 0.0 <= low < high <= 1.0:
        raise ConfigError(f"low, high: expected 0 <= low < high <= 1, got low={low!r}, high={high!r}")


def _check_args(group_size, degree, samples, iterations, monotonicity, min_rows, low, high, outlier_rounds,
                levels) -> None:
    if group_size is not None:
        check_int(group_size, "group_size", minimum=2)
    check_int(degree, "degree", minimum=2)
    check_int(samples, "samples", minimum=1)
    check_int(iterations, "iterations", minimum=1)
    check_positive(monotonicity, "monotonicity", allow_zero=True)
    check_int(min_rows, "min_rows", minimum=2)
    check_int(outlier_rounds, "outlier_rounds", minimum=0)
    check_int(levels, "levels", minimum=3)
    check_window(low, high)


def _sorted_stack(images: torch.Tensor, exposure: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Frame order by ascending exposure ``(B, N)`` and the sorted times (float64)."""
    t, order = exposure.to(_F64).sort(dim=1)
    return t, order


def calibrate_lee(
    images: torch.Tensor,
    exposure: torch.Tensor,
    *,
    group_size: int | None = 2,
    degree: int = 6,
    samples: int = 4000,
    iterations: int = 50,
    monotonicity: float = 1.0,
    min_rows: int = 20,
    low: float = 0.05,
    high: float = 0.98,
    outlier_rounds: int = 1,
    levels: int = 256,
) -> torch.Tensor:
    """Inverse camera response by rank minimisation on pixel correspondences (Lee et al. 2013).

    ``(B, N, C, H, W), (B, N) -> (B, C, L)``, normalised to ``g(z_mid) = 1`` like the other calibrators.

    Steps: frames sorted by exposure; about ``samples`` pixels on a regular grid
    (:func:`~torchhdr.calibration.sampling.sample_grid`); observation matrices of pixel correspondences (rows:
    sample pixels inside ``[low, high]`` in every column); :func:`solve_rank` on them, ``outlier_rounds`` rounds of
    outlier rejection (rows far from the rank-one fit) and re-solving; the exponential ambiguity resolved from the
    known exposure ratios (:func:`resolve_ambiguity`, seed 001 eq. 7); the curve sampled, made non-decreasing and
    normalised. Defaults (4000 samples, ``low = 0.05``) were chosen on the static protocol: at noise 0.01 on the
    real-HDR distribution, 1000 samples and ``low = 0.02`` gave a median of 0.0097 (41 curves), 4000 and 0.05 gave
    0.0053; dark values near the noise floor are the least linear part of the data.

    Which matrices: ``group_size=None`` is Lee et al.'s single matrix, the largest run of ``m`` consecutive
    exposures that still has ``min_rows`` valid rows (the start with most rows). The default ``group_size=2`` uses
    every run of ``m`` consecutive exposures, one matrix each (Badki et al.'s overlapping groups, seed 001
    section 3.1): measured on seed 001's static protocol (20 DoRF curves, log-uniform irradiance, 5 exposures a
    stop apart, 8-bit) the median inverse-CRF RMSE is 0.012 / 0.011 (noise 0 / 0.01) for the single matrix and
    about 0.0025 / 0.004 for pairs, because a single matrix of 5 columns only keeps the few pixels well exposed in
    every frame. It reads pixel correspondences, so frames must be aligned; moving objects are only partly handled
    by the outlier rejection (see :func:`~torchhdr.calibration.badki.calibrate_badki` for dynamic scenes).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``),
            ``N >= 2``, aligned.
        exposure: exposure times ``(B, N)`` (relative values allowed), positive and distinct per stack.
        group_size: frames per observation matrix (>= 2; every consecutive run), or None (Lee's single matrix).
        degree: polynomial degree ``n >= 2``.
        samples: requested number of grid samples (at most ``H * W`` are taken).
        iterations: Levenberg-Marquardt iterations per solve.
        monotonicity: weight of the negative-slope penalty.
        min_rows: fewest valid rows an observation matrix may have (>= 2).
        low, high: a value is valid (not under- or over-exposed) in ``[low, high]``.
        outlier_rounds: rounds of outlier rejection and re-solving (>= 0).
        levels: LUT size ``L`` (>= 3).

    Returns:
        inverse response LUT ``(B, C, L)``, non-decreasing, dtype and device of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack (``N < 2``, non-float, outside [0, 1]); no pair of
            consecutive exposures with ``min_rows`` valid sample pixels in some stack / channel.
        ExposureError: bad exposure times. DeviceError: exposure on another device. ConfigError: bad arguments.

    References:
        J.-Y. Lee, Y. Matsushita, B. Shi, I. S. Kweon, K. Ikeuchi, "Radiometric Calibration by Rank Minimization",
        IEEE TPAMI 35(1), 2013; seed 002 eq. 3.9-3.10; seed 001 section 3.1 (polynomial, eq. 7).

    Example:
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2.5, 0, 256).reshape(1, 1, 1, 16, 16)
        >>> stack = (scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).pow(1 / 2.2)
        >>> lut = calibrate_lee(stack, t, samples=256, min_rows=20, iterations=20)
        >>> lut.shape, bool((lut.diff(dim=-1) >= 0).all())
        (torch.Size([1, 1, 256]), True)
    """
    _check_args(group_size, degree, samples, iterations, monotonicity, min_rows, low, high, outlier_rounds, levels)
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n, c = images.shape[:3]
    if n < 2:
        raise ShapeError(f"images: expected at least 2 exposures (N >= 2) to calibrate, got shape {tuple(images.shape)}")
    check_exposure(exposure, b, n, distinct=True)
    check_same_device("images", images, "exposure", exposure)
    if b * c == 0:
        return images.new_zeros(b, c, levels)
    t, order = _sorted_stack(images, exposure)
    h, w = images.shape[-2:]
    grid = min(samples, h * w)  # a grid never denser than the image
    z = gather_samples(images, sample_grid(images, samples=grid)).to(_F64)  # (B, P, N, C)
    z = torch.gather(z, 2, order.reshape(b, 1, n, 1).expand_as(z))
    z = z.permute(0, 3, 1, 2).reshape(b * c, z.shape[1], n)  # (R, P, N)
    log_t = t.log().repeat_interleave(c, dim=0)  # (R, N)
    ok = (z >= low) & (z <= high)
    r = b * c
    dev = z.device
    if group_size is None:
        # Lee et al.: ONE matrix, the largest m (then the start with most rows) that keeps >= min_rows rows
        best_m = torch.zeros(r, dtype=torch.long, device=dev)
        best_s = torch.zeros(r, dtype=torch.long, device=dev)
        for m in range(2, n + 1):
            counts = torch.stack([ok[:, :, s : s + m].all(-1).sum(-1) for s in range(n - m + 1)], dim=-1)  # (R, S)
            cnt, start = counts.max(dim=-1)
            good = cnt >= min_rows
            best_m = torch.where(good, torch.full_like(best_m, m), best_m)
            best_s = torch.where(good, start, best_s)
    else:  # every run of m consecutive exposures (Badki et al.'s overlapping groups)
        m = min(group_size, n)
        best_m = torch.full((r,), m, dtype=torch.long, device=dev)
        counts = torch.stack([ok[:, :, s : s + m].all(-1).sum(-1) for s in range(n - m + 1)], dim=-1)
        best_m = torch.where(counts.max(-1).values >= min_rows, best_m, torch.zeros_like(best_m))
    if bool((best_m == 0).any()):
        bad = sorted({(i // c, i % c) for i in (best_m == 0).nonzero().flatten().tolist()})
        raise ValueRangeError(
            f"images: expected at least min_rows={min_rows} sample pixels inside [{low}, {high}] in consecutive "
            f"exposures, got fewer for (stack, channel) {bad}; lower min_rows or add samples"
        )
    coeffs = torch.zeros(r, degree - 1, dtype=_F64, device=dev)
    gamma = torch.ones(r, dtype=_F64, device=dev)
    for m in sorted(set(best_m.tolist())):
        idx = (best_m == m).nonzero().flatten()
        if group_size is None:
            starts = best_s[idx].unsqueeze(-1)  # (R', 1)
        else:
            starts = torch.arange(n - m + 1, device=dev).expand(idx.numel(), n - m + 1)  # (R', G)
        cols = starts.unsqueeze(-1) + torch.arange(m, device=dev)  # (R', G, m)
        zi = z[idx]  # (R', P, N)
        obs = torch.stack([torch.gather(zi, 2, cols[:, q].unsqueeze(1).expand(-1, zi.shape[1], m))
                           for q in range(cols.shape[1])], 1)  # (R', G, P, m)
        wt = ((obs >= low) & (obs <= high)).all(-1).to(_F64)  # (R', G, P)
        wt = wt * (wt.sum(-1, keepdim=True) >= min(min_rows, 3)).to(_F64)
        cf = solve_rank(obs, wt, degree=degree, iterations=iterations, monotonicity=monotonicity)
        for _ in range(outlier_rounds):
            wt = reject_outliers(obs, wt, cf)
            cf = solve_rank(obs, wt, degree=degree, iterations=iterations, monotonicity=monotonicity, init=cf)
        lt = torch.gather(log_t[idx].unsqueeze(1).expand(-1, cols.shape[1], n), 2, cols)  # (R', G, m)
        lo, hi = obs[..., :-1], obs[..., 1:]  # (R', G, P, m-1)
        lk = (lt[..., 1:] - lt[..., :-1]).unsqueeze(2).expand_as(lo)
        wp = wt.unsqueeze(-1).expand_as(lo)
        gamma[idx] = resolve_ambiguity(cf, lo.flatten(1), hi.flatten(1), lk.flatten(1), wp.flatten(1))
        coeffs[idx] = cf
    return finish_rank_response(coeffs, gamma, (b, c), levels=levels, dtype=images.dtype)


@register_op(
    "calibration.lee",
    inputs=("images", "exposure"),
    outputs=("response",),
    function=calibrate_lee,
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class CalibrateLee(HDROp):
    """Lee et al. (2013) rank-minimisation calibration on pixel correspondences: stack + times -> inverse response.

    ``(B, N, C, H, W), (B, N) -> (B, C, L)``; see :func:`calibrate_lee` for the arguments.

    Example:
        >>> op = CalibrateLee(samples=256, min_rows=20, iterations=10)
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2.5, 0, 256).reshape(1, 1, 1, 16, 16)
        >>> op((scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).sqrt(), t).shape
        torch.Size([1, 1, 256])
    """

    def __init__(
        self,
        *,
        group_size: int | None = 2,
        degree: int = 6,
        samples: int = 4000,
        iterations: int = 50,
        monotonicity: float = 1.0,
        min_rows: int = 20,
        low: float = 0.05,
        high: float = 0.98,
        outlier_rounds: int = 1,
        levels: int = 256,
    ) -> None:
        super().__init__()
        _check_args(group_size, degree, samples, iterations, monotonicity, min_rows, low, high, outlier_rounds, levels)
        self._store_config(
            group_size=group_size,
            degree=degree,
            samples=samples,
            iterations=iterations,
            monotonicity=float(monotonicity),
            min_rows=min_rows,
            low=float(low),
            high=float(high),
            outlier_rounds=outlier_rounds,
            levels=levels,
        )

    def forward(self, images: torch.Tensor, exposure: torch.Tensor) -> torch.Tensor:
        return calibrate_lee(images, exposure, **self.get_config())
