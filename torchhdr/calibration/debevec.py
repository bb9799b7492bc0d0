"""Camera response recovery by Debevec & Malik (1997): least squares on log exposures with a smoothness prior.

The solver minimises (seed 002, eq. 3.8, in the form of Debevec's published code, which OpenCV and colour-hdri
follow: lambda multiplies the smoothness residual)

    O = sum_p sum_n [w(Z_pn) (g(Z_pn) - ln E_p - ln t_n)]^2 + sum_{z=1}^{L-2} [lambda w(z) g''(z)]^2,
    subject to g(z_mid) = 0,  z_mid = L // 2,

over the log inverse response ``g`` at ``L`` levels and the log irradiances ``ln E_p`` of the ``P`` samples, with
``g''(z) = g(z-1) - 2 g(z) + g(z+1)``. The irradiances are eliminated exactly (for fixed ``g`` the optimal
``ln E_p`` is the ``w^2``-weighted mean of ``g(Z_pn) - ln t_n``), leaving an ``L x L`` symmetric positive
(semi-)definite system per stack and channel that is solved batched over ``B * C`` in float64 by a Cholesky
factorisation. This is the same minimiser as the SVD / ``lstsq`` solution of the full ``(P N + L - 1) x (L + P)``
system; unknowns the data do not constrain (levels with no weighted observation and no smoothness row, samples
whose observations all weigh 0) are set to 0, which is what the minimum-norm ``lstsq`` solution gives them.
"""

from __future__ import annotations

import torch

from ..core.checks import (
    check_choice,
    check_exposure,
    check_finite,
    check_float,
    check_frames,
    check_int,
    check_positive,
    check_range,
    check_same_device,
)
from ..core.numerics import codes_to_float
from ..core.errors import ExposureError, ShapeError
from ..core.registry import HDROp, register_op
from ..merge.weights import weights_hat
from .sampling import gather_samples, sample_grid, sample_histogram, sample_random

__all__ = [
    "DEBEVEC_WEIGHTS",
    "DEBEVEC_SAMPLING",
    "debevec_level_weights",
    "solve_debevec",
    "finalize_log_response",
    "isotonic_increasing",
    "calibrate_debevec",
    "CalibrateDebevec",
]

#: weighting functions of the solver, see :func:`debevec_level_weights`
DEBEVEC_WEIGHTS = ("hat", "opencv", "colour")
#: sample selection methods, see :mod:`torchhdr.calibration.sampling`
DEBEVEC_SAMPLING = ("grid", "random", "histogram")


def debevec_level_weights(
    levels: int = 256, *, weights: str = "hat", dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
) -> torch.Tensor:
    """Weight of each of the ``L`` levels ``z_i = i / (L - 1)`` used by the Debevec solver.

    ``-> (L,)``. The overall scale of the weights does not change the solution (data and smoothness terms share it);
    only the shape matters.

    * ``"hat"``: Debevec & Malik's hat (eq. 3.15) on [0, 1], ``w(z) = z`` for ``z <= 1/2``, ``1 - z`` above
      (:func:`torchhdr.merge.weights.weights_hat`); 0 at both ends.
    * ``"opencv"``: OpenCV's ``CalibrateDebevec`` weights on integer levels (``L = 256``: ``w(0) = w(255) = 1e-6``,
      ``w(i) = i`` for ``i < 128``, ``255 - i`` above; generalised with ``L // 2`` and ``L - 1``).
    * ``"colour"``: colour-hdri's ``weighting_function_Debevec1997``: the hat on ``[0.01, 0.99]`` (0 outside),
      divided by its maximum over the levels.

    Args:
        levels: number of levels ``L`` (>= 3).
        weights: one of ``"hat"``, ``"opencv"``, ``"colour"``.
        dtype, device: of the result.

    Returns:
        non-negative weights ``(L,)``.

    Example:
        >>> debevec_level_weights(5, weights="hat").tolist()
        [0.0, 0.25, 0.5, 0.25, 0.0]
    """
    check_int(levels, "levels", minimum=3)
    check_choice(weights, "weights", DEBEVEC_WEIGHTS)
    z = torch.linspace(0.0, 1.0, levels, dtype=torch.float64, device=device)
    if weights == "hat":
        w = weights_hat(z)
    elif weights == "opencv":
        i = torch.arange(levels, dtype=torch.float64, device=device)
        w = torch.where(i < levels // 2, i, (levels - 1) - i)
        w[0] = w[-1] = 1e-6
    else:
        w = torch.where(z <= 0.5, z - 0.01, 0.99 - z)
        w = (w / w.max()).clamp_min(0.0)
    return w.to(dtype)


def solve_debevec(
    samples: torch.Tensor,
    log_exposure: torch.Tensor,
    *,
    smoothness: float = 10.0,
    levels: int = 256,
    weights: str = "hat",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Solve Debevec & Malik's least-squares system for the log inverse response and the log irradiances.

    ``(B, P, N, C), (B, N) -> (B, C, L), (B, P, C)``. Sample values are quantised to levels ``round(Z (L - 1))``.
    The result is the exact minimiser of eq. 3.8 with ``g(z_mid) = 0`` (``z_mid = L // 2``); levels and samples that
    no equation constrains are 0 (the minimum-norm convention of ``lstsq``), so the raw curve can hold such holes:
    :func:`finalize_log_response` fills them. Computed in float64 (normal equations with the irradiances
    eliminated, batched Cholesky), returned in the dtype of ``samples``.

    Args:
        samples: sample values ``Z`` ``(B, P, N, C)`` in [0, 1] (see :mod:`torchhdr.calibration.sampling`).
        log_exposure: natural log of the exposure times ``(B, N)`` (any constant offset only shifts ``ln E``).
        smoothness: ``lambda`` (>= 0), multiplying the weighted second-difference residuals.
        levels: number of levels ``L`` (>= 3), 256 for 8-bit data.
        weights: ``"hat"``, ``"opencv"`` or ``"colour"`` (see :func:`debevec_level_weights`).

    Returns:
        ``(log_g, log_E)``: log inverse response ``(B, C, L)`` and log irradiance of each sample ``(B, P, C)``.

    Raises:
        ShapeError: ``samples`` not ``(B, P, N, C)`` or ``log_exposure`` not ``(B, N)``.
        DTypeError: non-float inputs.
        ValueRangeError: samples outside [0, 1] or not finite.
        ExposureError: non-finite log exposures.
        ConfigError: bad ``smoothness``, ``levels`` or ``weights``.

    References:
        P. E. Debevec and J. Malik, "Recovering High Dynamic Range Radiance Maps from Photographs", SIGGRAPH 1997;
        seed 002 (O. Gallo and P. Sen, "Stack-Based Algorithms for HDR Capture and Reconstruction"), eq. 3.8.

    Example:
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> e = torch.logspace(-2, 0, 50).reshape(1, 50, 1, 1)
        >>> z = (e * t.reshape(1, 1, 3, 1)).clamp(0, 1).sqrt()  # gamma-2 camera
        >>> log_g, log_e = solve_debevec(z, t.log(), levels=64)
        >>> log_g.shape, log_e.shape
        (torch.Size([1, 1, 64]), torch.Size([1, 50, 1]))
    """
    log_g, log_e, _ = _solve_debevec(samples, log_exposure, smoothness=smoothness, levels=levels, weights=weights)
    return log_g.to(samples.dtype), log_e.to(samples.dtype)


def _solve_debevec(
    samples: torch.Tensor, log_exposure: torch.Tensor, *, smoothness: float, levels: int, weights: str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`solve_debevec` in float64, plus the bool mask ``(B, C, L)`` of the levels no equation constrained."""
    check_float(samples, "samples")
    if samples.dim() != 4:
        raise ShapeError(f"samples: expected a 4-D tensor (B, P, N, C) of sample values, got shape {tuple(samples.shape)}")
    check_finite(samples, "samples")
    check_range(samples, "samples", 0.0, 1.0)
    b, p, n, c = samples.shape
    check_float(log_exposure, "log_exposure")
    if tuple(log_exposure.shape) != (b, n):
        raise ShapeError(
            f"log_exposure: expected shape (B, N) = ({b}, {n}) matching samples (B, P, N, C) = {tuple(samples.shape)}, "
            f"got {tuple(log_exposure.shape)}"
        )
    if not bool(torch.isfinite(log_exposure).all()):
        raise ExposureError(f"log_exposure: expected finite log exposure times, got {log_exposure.tolist()}")
    check_same_device("samples", samples, "log_exposure", log_exposure)
    smoothness = check_positive(smoothness, "smoothness", allow_zero=True)
    check_int(levels, "levels", minimum=3)
    check_choice(weights, "weights", DEBEVEC_WEIGHTS)

    f64, dev = torch.float64, samples.device
    n_lev = levels
    wl = debevec_level_weights(n_lev, weights=weights, device=dev)  # (L,)
    idx = (samples.to(f64) * (n_lev - 1)).round().long().clamp(0, n_lev - 1)  # (B, P, N, C)
    idx = idx.permute(0, 3, 1, 2)  # (B, C, P, N)
    w2 = wl[idx].square()  # (B, C, P, N)
    bt = log_exposure.to(f64).reshape(b, 1, 1, n)  # (B, 1, 1, N)

    s = w2.sum(dim=3)  # (B, C, P)
    t = (w2 * bt).sum(dim=3)  # (B, C, P)
    ok = s > 0
    inv_s = torch.where(ok, 1.0 / torch.where(ok, s, torch.ones_like(s)), torch.zeros_like(s))

    # Reduced normal equations with ln E eliminated, assembled sparsely (each sample touches <= N levels):
    #   H = sum_obs w2 e_z e_z^T - sum_p (1 / s_p) u_p u_p^T,  u_p = sum_n w2_pn e_{z_pn}
    #   r = sum_obs w2 (ln t_n - t_p / s_p) e_z,               t_p = sum_n w2_pn ln t_n
    bc = b * c
    flat_idx = idx.reshape(bc, p * n)
    diag = torch.zeros(bc, n_lev, dtype=f64, device=dev).scatter_add_(1, flat_idx, w2.reshape(bc, p * n))
    rhs = torch.zeros(bc, n_lev, dtype=f64, device=dev).scatter_add_(
        1, flat_idx, (w2 * (bt - (t * inv_s).unsqueeze(-1))).reshape(bc, p * n)
    )
    pair_idx = idx.unsqueeze(-1) * n_lev + idx.unsqueeze(-2)  # (B, C, P, N, N): z_pn * L + z_pm
    pair_val = w2.unsqueeze(-1) * w2.unsqueeze(-2) * inv_s[..., None, None]
    # start from the data-independent part: smoothness + gauge row, then scatter the data terms into it
    hess = _prior_hessian(n_lev, smoothness, wl).reshape(1, n_lev * n_lev).repeat(bc, 1)
    hess.scatter_add_(1, pair_idx.reshape(bc, p * n * n), -pair_val.reshape(bc, p * n * n))
    hess = hess.reshape(b, c, n_lev, n_lev)
    hdiag = hess.diagonal(dim1=-2, dim2=-1)  # a view: in-place updates write into hess (our own buffer)
    hdiag.add_(diag.reshape(b, c, n_lev))
    rhs = rhs.reshape(b, c, n_lev)

    # Unknowns no equation touches (zero row and column, up to round-off): pin them to 0 (min-norm convention).
    # A PSD matrix with H_ii = 0 has row and column i zero, so a unit diagonal there decouples them exactly.
    tol = hdiag.amax(dim=-1, keepdim=True) * (n_lev * torch.finfo(f64).eps)
    free = hdiag <= tol  # (B, C, L)
    hdiag.add_(free.to(f64))
    rhs = torch.where(free, torch.zeros_like(rhs), rhs)

    log_g = _spd_solve(hess, rhs)  # (B, C, L)
    # ln E_p = sum_n w2 (g(Z_pn) - ln t_n) / sum_n w2 (0 where all weights vanish).
    g_at = torch.gather(log_g, 2, idx.reshape(b, c, p * n)).reshape(b, c, p, n)
    log_e = ((w2 * g_at).sum(dim=3) - t) * inv_s  # (B, C, P)
    return log_g, log_e.transpose(1, 2).contiguous(), free


def _prior_hessian(n_lev: int, smoothness: float, wl: torch.Tensor) -> torch.Tensor:
    """``D^T D + e_mid e_mid^T``: the smoothness rows ``lambda w(z_i) [1, -2, 1]`` (interior ``i``) and the gauge row."""
    dev = wl.device
    interior = torch.arange(1, n_lev - 1, device=dev)
    rows = torch.arange(n_lev - 2, device=dev)
    d2 = torch.zeros(n_lev - 2, n_lev, dtype=torch.float64, device=dev)
    d2[rows, interior - 1] = 1.0
    d2[rows, interior] = -2.0
    d2[rows, interior + 1] = 1.0
    d2 = d2 * (smoothness * wl[1:-1].to(torch.float64)).unsqueeze(1)
    prior = d2.T @ d2
    prior[n_lev // 2, n_lev // 2] += 1.0
    return prior


def _spd_solve(hess: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Solve ``H x = rhs`` for symmetric positive (semi-)definite ``H`` ``(..., L, L)``: Cholesky, or a pseudo-inverse
    (minimum norm) for the rare singular systems (e.g. ``smoothness = 0`` with levels unlinked by the data)."""
    if hess.shape[0] * hess.shape[1] == 0:
        return rhs.clone()
    chol, info = torch.linalg.cholesky_ex(hess)
    x = torch.cholesky_solve(rhs.unsqueeze(-1), chol).squeeze(-1)
    bad = info != 0
    if bool(bad.any()):
        x_pinv = (torch.linalg.pinv(hess, hermitian=True) @ rhs.unsqueeze(-1)).squeeze(-1)
        x = torch.where(bad.unsqueeze(-1), x_pinv, x)
    return x


def finalize_log_response(log_g: torch.Tensor, *, constrained: torch.Tensor | None = None) -> torch.Tensor:
    """Turn a raw Debevec log curve into a usable linear inverse response LUT.

    ``(B, C, L) -> (B, C, L)``: ``exp`` of the log curve after

    1. **filling** the levels that no equation constrained (``constrained`` False; :func:`calibrate_debevec` passes
       the levels the solver found free, e.g. the ends under the ``"colour"`` weights): interior gaps by linear
       interpolation of the log curve between the nearest constrained levels, the ends by holding the nearest
       constrained value;
    2. **monotone projection**: the least-squares non-decreasing fit of the log curve (:func:`isotonic_increasing`),
       which leaves monotone stretches untouched and replaces each run that violates monotonicity by its mean
       (where the raw curve dips at a badly sampled end, e.g. near saturation);
    3. re-normalising so that ``g(z_mid) = 1`` again, ``z_mid = (L // 2) / (L - 1)`` (the solver's gauge, OpenCV's
       convention: 1 at mid-grey).

    The result is positive (``exp``) and non-decreasing.

    Args:
        log_g: raw log curve from :func:`solve_debevec`, ``(B, C, L)``.
        constrained: optional bool ``(L,)`` or ``(B, C, L)``: the levels to keep as they are (default: all).

    Returns:
        linear inverse response ``(B, C, L)``, dtype of ``log_g``.

    Raises:
        ShapeError: ``log_g`` is not 3-D or ``constrained`` does not broadcast to it.

    Example:
        >>> lut = finalize_log_response(torch.tensor([[[-2.0, -3.0, 0.0, 0.5, 0.3]]]))
        >>> [round(v, 4) for v in lut[0, 0].log().tolist()]
        [-2.5, -2.5, 0.0, 0.4, 0.4]
    """
    check_float(log_g, "log_g")
    if log_g.dim() != 3 or log_g.shape[-1] < 1:
        raise ShapeError(f"log_g: expected a 3-D tensor (B, C, L), got shape {tuple(log_g.shape)}")
    n_lev = log_g.shape[-1]
    dev = log_g.device
    if constrained is None:
        constrained = torch.ones(n_lev, dtype=torch.bool, device=dev)
    try:
        torch.broadcast_shapes(tuple(constrained.shape), tuple(log_g.shape))
    except RuntimeError:
        raise ShapeError(
            f"constrained: expected a bool mask broadcastable to {tuple(log_g.shape)}, got {tuple(constrained.shape)}"
        ) from None
    constrained = constrained.to(device=dev, dtype=torch.bool).expand_as(log_g)
    x = log_g.to(torch.float64)
    lev = torch.arange(n_lev, device=dev).expand_as(x)
    big = n_lev + 1
    # nearest constrained level at or below / at or above each level
    below = torch.where(constrained, lev, torch.full_like(lev, -1)).cummax(dim=-1).values
    above = torch.where(constrained, lev, torch.full_like(lev, big)).flip(-1).cummin(dim=-1).values.flip(-1)
    has_b, has_a = below >= 0, above < big
    xb = torch.gather(x, -1, below.clamp(0, n_lev - 1))
    xa = torch.gather(x, -1, above.clamp(0, n_lev - 1))
    span = (above - below).clamp_min(1).to(x.dtype)
    frac = (lev - below).to(x.dtype) / span
    interp = xb + frac * (xa - xb)
    filled = torch.where(has_b & has_a, interp, torch.where(has_b, xb, xa))
    filled = torch.where(has_b | has_a, filled, torch.zeros_like(filled))
    filled = torch.where(constrained, x, filled)
    mono = isotonic_increasing(filled)
    mid = n_lev // 2
    return torch.exp(mono - mono[..., mid : mid + 1]).to(log_g.dtype)


def isotonic_increasing(x: torch.Tensor) -> torch.Tensor:
    """Least-squares non-decreasing fit along the last dimension (isotonic regression), vectorised.

    ``(..., L) -> (...,  L)``: ``y = argmin ||y - x||^2`` over non-decreasing ``y``, by the min-max formula
    ``y_i = max_{j <= i} min_{k >= i} mean(x_j..x_k)`` (Robertson, Wright & Dykstra 1988) evaluated on an
    ``L x L`` table of window means (fine for LUT sizes; memory ``O(L^2)`` per curve). Monotone inputs come back
    unchanged (up to round-off).

    Args:
        x: values, any leading shape, floating point.

    Returns:
        non-decreasing values, same shape and dtype.

    Example:
        >>> isotonic_increasing(torch.tensor([1.0, 3.0, 2.0, 4.0])).tolist()
        [1.0, 2.5, 2.5, 4.0]
    """
    check_float(x, "x")
    n_lev = x.shape[-1]
    if n_lev < 2:
        return x.clone()
    xd = x.to(torch.float64)
    csum = torch.nn.functional.pad(xd.cumsum(dim=-1), (1, 0))  # (..., L + 1), csum[k] = x_0 + ... + x_{k-1}
    # The k axis is built reversed (k = L - 1 - r) so that "min over k >= i" is a forward cummin; only the small
    # (..., L) vectors are flipped (flip on the (L, L) table is slow on CPU).
    csum_rev = csum[..., 1:].flip(-1)  # [r] -> csum[L - r]
    j = torch.arange(n_lev, device=x.device)
    span = (n_lev - j.unsqueeze(0) - j.unsqueeze(1)).to(torch.float64)  # [j, r] -> k - j + 1 = L - r - j
    valid = span > 0  # k >= j
    means = (csum_rev.unsqueeze(-2) - csum[..., :-1].unsqueeze(-1)) / span.clamp_min(1.0)  # [..., j, r]
    means = torch.where(valid, means, torch.full_like(means, float("inf")))
    inner = means.cummin(dim=-1).values  # [j, r]: min over k >= L - 1 - r = i of mean(x_j..x_k)
    inner = torch.where(valid, inner, torch.full_like(inner, float("-inf")))  # keep j <= i
    return inner.amax(dim=-2).flip(-1).to(x.dtype)


def calibrate_debevec(
    images: torch.Tensor,
    exposure: torch.Tensor,
    *,
    samples: int = 70,
    sampling: str = "grid",
    smoothness: float = 10.0,
    levels: int = 256,
    weights: str = "hat",
    seed: int | None = None,
) -> torch.Tensor:
    """Recover the inverse camera response of each stack and channel (Debevec & Malik 1997).

    ``(B, N, C, H, W), (B, N) -> (B, C, L)``: linear inverse response ``g`` at levels ``z_i = i / (L - 1)``,
    normalised to ``g(z_mid) = 1`` with ``z_mid = (L // 2) / (L - 1)`` (OpenCV's convention: 1 at mid-grey).

    Steps (all public): pick samples (:func:`~torchhdr.calibration.sampling.sample_grid`,
    :func:`~torchhdr.calibration.sampling.sample_random` or
    :func:`~torchhdr.calibration.sampling.sample_histogram`), solve eq. 3.8 (:func:`solve_debevec`), then fill the
    unconstrained levels and make the curve monotone (:func:`finalize_log_response`). Parity settings:
    OpenCV ``createCalibrateDebevec(70, 10, False)`` = ``sampling="grid", samples=70, smoothness=10,
    weights="opencv"``; colour-hdri ``g_solve`` = ``sampling="histogram", samples=1000, smoothness=30,
    weights="colour"``.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``),
            ``N >= 2``; values are quantised to
            ``round(Z (L - 1))``.
        exposure: exposure times ``(B, N)`` in seconds (relative values are fine), positive and distinct per stack.
        samples: number of sample pixels (grid: about this many; random: exactly; histogram: CDF levels).
        sampling: ``"grid"``, ``"random"`` or ``"histogram"``.
        smoothness: ``lambda`` (>= 0).
        levels: LUT size ``L`` (>= 3); 256 for 8-bit data.
        weights: ``"hat"``, ``"opencv"`` or ``"colour"`` (see :func:`debevec_level_weights`).
        seed: seed of the CPU generator used by ``sampling="random"`` (``None``: torch's global generator).

    Returns:
        inverse response LUT ``(B, C, L)``, positive and non-decreasing, dtype and device of ``images``.

    Raises:
        ShapeError: ``images`` not ``(B, N, C, H, W)`` or ``N < 2``.
        DTypeError: non-float images.
        ValueRangeError: images outside [0, 1] or not finite.
        ExposureError: exposure missing, of the wrong shape, not positive or not distinct.
        DeviceError: images and exposure on different devices.
        ConfigError: bad keyword argument.

    References:
        P. E. Debevec and J. Malik, "Recovering High Dynamic Range Radiance Maps from Photographs", SIGGRAPH 1997;
        seed 002, eq. 3.8. OpenCV ``cv::CalibrateDebevec``; colour-hdri ``g_solve``.

    Example:
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2, 0, 64).reshape(1, 1, 1, 8, 8).expand(1, 3, 3, 8, 8)
        >>> stack = (scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).sqrt()
        >>> lut = calibrate_debevec(stack, t, samples=64)
        >>> lut.shape
        torch.Size([1, 3, 256])
    """
    _check_args(samples, sampling, smoothness, levels, weights, seed)
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n = images.shape[:2]
    if n < 2:
        raise ShapeError(f"images: expected at least 2 exposures (N >= 2) to calibrate, got shape {tuple(images.shape)}")
    check_exposure(exposure, b, n, distinct=True)
    check_same_device("images", images, "exposure", exposure)
    if sampling == "histogram":
        z = sample_histogram(images, samples=samples, levels=levels)
    else:
        if sampling == "grid":
            idx = sample_grid(images, samples=samples)
        else:
            gen = torch.Generator().manual_seed(seed) if seed is not None else None
            idx = sample_random(images, samples=samples, generator=gen)
        z = gather_samples(images, idx)
    log_g, _, free = _solve_debevec(
        z, exposure.to(torch.float64).log(), smoothness=smoothness, levels=levels, weights=weights
    )
    return finalize_log_response(log_g, constrained=~free).to(images.dtype)


def _check_args(samples, sampling, smoothness, levels, weights, seed) -> None:
    check_int(samples, "samples", minimum=2)
    check_choice(sampling, "sampling", DEBEVEC_SAMPLING)
    check_positive(smoothness, "smoothness", allow_zero=True)
    check_int(levels, "levels", minimum=3)
    check_choice(weights, "weights", DEBEVEC_WEIGHTS)
    if seed is not None:
        check_int(seed, "seed", minimum=0)


@register_op(
    "calibration.debevec",
    inputs=("images", "exposure"),
    outputs=("response",),
    function=calibrate_debevec,
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class CalibrateDebevec(HDROp):
    """Debevec & Malik (1997) camera response calibration: stack + exposure times -> inverse response LUT.

    ``(B, N, C, H, W), (B, N) -> (B, C, L)``; see :func:`calibrate_debevec` for the arguments. Deterministic for
    ``sampling="grid"`` / ``"histogram"`` and for ``"random"`` with a ``seed``.

    Example:
        >>> op = CalibrateDebevec(samples=64, smoothness=10.0)
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2, 0, 64).reshape(1, 1, 1, 8, 8).expand(1, 3, 3, 8, 8)
        >>> op((scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).sqrt(), t).shape
        torch.Size([1, 3, 256])
    """

    def __init__(
        self,
        *,
        samples: int = 70,
        sampling: str = "grid",
        smoothness: float = 10.0,
        levels: int = 256,
        weights: str = "hat",
        seed: int | None = None,
    ) -> None:
        super().__init__()
        _check_args(samples, sampling, smoothness, levels, weights, seed)
        self._store_config(
            samples=samples, sampling=sampling, smoothness=float(smoothness), levels=levels, weights=weights, seed=seed
        )

    def forward(self, images: torch.Tensor, exposure: torch.Tensor) -> torch.Tensor:
        return calibrate_debevec(images, exposure, **self.get_config())
