"""Radiometric self-calibration by Mitsunaga & Nayar (1999): polynomial inverse response + exposure-ratio refinement.

The inverse response is a polynomial of order ``K`` (seed 002, eq. 3.5) with Mitsunaga & Nayar's constraints
``g(0) = 0`` and ``g(1) = 1`` (``c_0 = 0``, ``c_K = 1 - sum_{k=1}^{K-1} c_k``)::

    g(z) = sum_{k=0}^{K} c_k z^k = z^K + sum_{k=1}^{K-1} c_k (z^k - z^K)

For each pair of consecutive exposures ``q, q + 1`` (sorted by exposure) with ratio ``R_q = e_q / e_{q+1}`` the
error (seed 002, eq. 3.6)

    E = sum_p sum_q w_pq [g(M_{p,q}) - R_q g(M_{p,q+1})]^2,   w_pq in {0, 1}: both values in [0.05, 0.95],

is linear least squares in the free coefficients ``c_1 .. c_{K-1}`` for fixed ratios (solved batched over
``B * C`` in float64 with :func:`torch.linalg.lstsq`). The ratios are then updated from the well-exposed samples
of every channel (an exposure ratio is shared by the channels), either by Mitsunaga & Nayar's mean
``R_q = mean_{p, c} g(M_{p,q}) / g(M_{p,q+1})`` (``ratio_update="mean"``) or, by default, by the exact minimiser of
``E`` for fixed ``g``, ``R_q = sum g(M_{p,q}) g(M_{p,q+1}) / sum g(M_{p,q+1})^2`` (``"lstsq"``: more stable on
curves that a low-order polynomial fits poorly near 0, e.g. gamma 2.2), and the two steps alternate until the ratios
and the curve change by less than ``tol``.

Note the exponential ambiguity of self-calibration (Grossberg & Nayar 2003): if ``(g, R)`` fits, so does
``(g^gamma, R^gamma)``; refinement can therefore only correct ratio errors that are inconsistent with such a
family (e.g. not all ratios wrong by the same power), and it converges to the fixed point nearest the start.
"""

from __future__ import annotations

import torch

from ..core.checks import (
    check_choice,
    check_exposure,
    check_float,
    check_frames,
    check_int,
    check_ndim,
    check_positive,
    check_same_device,
    check_values,
)
from ..core.numerics import codes_to_float
from ..core.errors import ConfigError, ExposureError, ShapeError, ValueRangeError
from ..core.registry import HDROp, register_op
from .models import polynomial_lut, project_monotone
from .sampling import gather_samples, sample_grid

__all__ = ["RATIO_UPDATES", "CalibrateMitsunagaNayar", "calibrate_mitsunaga_nayar", "solve_mitsunaga_nayar"]

#: well-exposed window of the sample values used in the fit and the ratio update
WELL_EXPOSED = (0.05, 0.95)

#: ratio updates of :func:`solve_mitsunaga_nayar`
RATIO_UPDATES = ("lstsq", "mean")


def _check_solver_args(order, max_iter, tol, refine_ratios, ratio_update) -> None:
    check_int(order, "order", minimum=1)
    check_choice(ratio_update, "ratio_update", RATIO_UPDATES)
    check_int(max_iter, "max_iter", minimum=1)
    check_positive(tol, "tol", allow_zero=True)
    if not isinstance(refine_ratios, bool):
        raise ConfigError(f"refine_ratios: expected a bool, got {type(refine_ratios).__name__} {refine_ratios!r}")


def _poly_eval(free: torch.Tensor, z: torch.Tensor, order: int) -> torch.Tensor:
    """``g(z) = z^K + sum_k free_k (z^k - z^K)``; ``free (BC, K-1)``, ``z (BC, ...)`` -> same shape as ``z``."""
    top = z**order
    out = top
    for k in range(1, order):
        out = out + free[:, k - 1].reshape(-1, *([1] * (z.dim() - 1))) * (z**k - top)
    return out


def solve_mitsunaga_nayar(
    samples: torch.Tensor,
    ratios: torch.Tensor,
    *,
    order: int = 3,
    max_iter: int = 20,
    tol: float = 1e-6,
    refine_ratios: bool = True,
    ratio_update: str = "lstsq",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mitsunaga & Nayar's alternating least squares on sample values: polynomial coefficients and exposure ratios.

    ``(B, P, N, C), (B, N - 1) -> (B, C, K + 1), (B, N - 1)``. Frame ``q`` and ``q + 1`` of ``samples`` are
    consecutive exposures with ratio ``ratios[:, q] = e_q / e_{q+1}`` (``g(M_q) = R_q g(M_{q+1})``). See the module
    docstring for the error and the updates. Early stopping (``tol > 0``) reads the change back to the host once per
    iteration; each stack stops on its own (a converged stack keeps its estimate).

    Args:
        samples: sample values ``Z`` ``(B, P, N, C)`` in [0, 1] (e.g. from
            :func:`~torchhdr.calibration.sampling.gather_samples`), ``N >= 2``.
        ratios: initial exposure ratios ``(B, N - 1)``, finite and > 0.
        order: polynomial order ``K >= 1`` (``K = 1``: linear response, only the ratios are refined).
        max_iter: maximum number of (coefficient, ratio) iterations (>= 1); ignored without ``refine_ratios``.
        tol: stop once ``max |dR / R|`` and the largest change of ``g`` on the samples fall below ``tol`` (>= 0).
        refine_ratios: alternate with the ratio update; False solves once for the coefficients with fixed ratios.
        ratio_update: ``"lstsq"`` (default): ``R_q = sum g(M_q) g(M_{q+1}) / sum g(M_{q+1})^2``, the exact minimiser
            of ``E`` for fixed ``g`` (the alternation is then coordinate descent on ``E``); ``"mean"``: Mitsunaga &
            Nayar's ``R_q = mean g(M_q) / g(M_{q+1})``, which weighs dark samples (where a low-order polynomial
            fits worst) as much as bright ones and drifts further along the ambiguity, e.g. on a gamma-2.2 curve.

    Returns:
        ``(coeffs, ratios)``: ascending-power coefficients ``(B, C, K + 1)`` with ``c_0 = 0`` and ``sum c = 1``
        (:func:`~torchhdr.calibration.models.polynomial_lut` turns them into a LUT), and the (refined) ratios
        ``(B, N - 1)``; dtype and device of ``samples`` (computed in float64).

    Raises:
        DTypeError / ShapeError / ValueRangeError: non-float, bad shapes, non-finite or out-of-range samples, or a
            stack and channel with fewer than ``K`` well-exposed sample pairs.
        ExposureError: ratios not finite and positive.
        DeviceError: samples and ratios on different devices.
        ConfigError: bad keyword argument.

    References:
        T. Mitsunaga and S. K. Nayar, "Radiometric Self Calibration", CVPR 1999; seed 002 (O. Gallo and P. Sen,
        "Stack-Based Algorithms for HDR Capture and Reconstruction"), eq. 3.5-3.6.

    Example:
        >>> m = torch.linspace(0.1, 0.45, 50, dtype=torch.float64)
        >>> z = torch.stack([m, 2 * m], dim=-1).reshape(1, 50, 2, 1)  # linear response, ratio 1/2
        >>> c, r = solve_mitsunaga_nayar(z, torch.tensor([[0.4]], dtype=torch.float64), order=1)
        >>> round(float(r), 6)
        0.5
    """
    _check_solver_args(order, max_iter, tol, refine_ratios, ratio_update)
    check_float(samples, "samples")
    check_ndim(samples, 4, "samples", "(B, P, N, C)")
    check_values(samples, "samples")
    b, p, n, c = samples.shape
    if n < 2:
        raise ShapeError(f"samples: expected at least 2 exposures (N >= 2), got shape {tuple(samples.shape)}")
    if samples.numel() and bool(((samples < 0) | (samples > 1)).any()):
        raise ValueRangeError(
            f"samples: expected values in [0, 1], got range [{float(samples.min()):.6g}, {float(samples.max()):.6g}]"
        )
    if not isinstance(ratios, torch.Tensor) or not ratios.is_floating_point():
        raise ExposureError(f"ratios: expected a (B, N - 1) = ({b}, {n - 1}) float tensor, got {ratios!r}"[:200])
    if tuple(ratios.shape) != (b, n - 1):
        raise ExposureError(f"ratios: expected shape (B, N - 1) = ({b}, {n - 1}), got {tuple(ratios.shape)}")
    check_same_device("samples", samples, "ratios", ratios)
    if ratios.numel() and not bool((torch.isfinite(ratios) & (ratios > 0)).all()):
        raise ExposureError(f"ratios: expected finite exposure ratios > 0, got {ratios.tolist()}")
    f64, dev = torch.float64, samples.device
    bc = b * c
    if bc == 0:
        return samples.new_zeros(b, c, order + 1), ratios.clone()

    z = samples.to(f64).permute(0, 3, 1, 2).reshape(bc, p, n)  # (BC, P, N)
    lo, hi = WELL_EXPOSED
    good = (z >= lo) & (z <= hi)
    za, zb = z[..., :-1], z[..., 1:]  # (BC, P, N-1): frame q and q + 1
    w = (good[..., :-1] & good[..., 1:]).to(f64)  # both well exposed
    count = w.sum(dim=(1, 2))  # (BC,)
    if bool((count < order).any()):
        bad = (count < order).nonzero().flatten().tolist()
        raise ValueRangeError(
            f"samples: expected at least order = {order} sample pairs well exposed ({lo}..{hi}) in both frames for "
            f"every stack and channel, got fewer in (stack * C + channel) {bad}"
        )
    n_free = order - 1
    # basis columns (z^k - z^K), k = 1..K-1, for both frames of each pair
    top_a, top_b = za**order, zb**order
    if n_free:
        ks = range(1, order)
        basis_a = torch.stack([za**k - top_a for k in ks], dim=-1)  # (BC, P, N-1, K-1)
        basis_b = torch.stack([zb**k - top_b for k in ks], dim=-1)
    sw = w.sqrt()

    def fit(r: torch.Tensor) -> torch.Tensor:  # r (B, N-1) -> free coefficients (BC, K-1)
        if not n_free:
            return torch.zeros(bc, 0, dtype=f64, device=dev)
        rr = r.repeat_interleave(c, dim=0).reshape(bc, 1, n - 1)  # (BC, 1, N-1)
        a = (basis_a - rr.unsqueeze(-1) * basis_b) * sw.unsqueeze(-1)
        y = (top_a - rr * top_b) * sw
        sol = torch.linalg.lstsq(a.reshape(bc, -1, n_free), -y.reshape(bc, -1, 1)).solution
        return sol.squeeze(-1)

    def update(free: torch.Tensor, r_old: torch.Tensor) -> torch.Tensor:  # new ratios (B, N-1)
        ga, gb = _poly_eval(free, za, order), _poly_eval(free, zb, order)
        ok = w.bool() & (gb > torch.finfo(f64).tiny)
        zero = torch.zeros_like(ga)
        if ratio_update == "mean":  # Mitsunaga & Nayar: mean_{p, c} g(M_q) / g(M_{q+1})
            num = torch.where(ok, ga / torch.where(ok, gb, torch.ones_like(gb)), zero)
            den = ok.to(f64)
        else:  # exact minimiser of E over R_q for fixed g: sum g(M_q) g(M_{q+1}) / sum g(M_{q+1})^2
            num, den = torch.where(ok, ga * gb, zero), torch.where(ok, gb * gb, zero)
        num = num.reshape(b, c, p, n - 1).sum(dim=(1, 2))
        den = den.reshape(b, c, p, n - 1).sum(dim=(1, 2))
        pos = den > 0
        new = torch.where(pos, num / torch.where(pos, den, torch.ones_like(den)), r_old)
        return torch.where(new > 0, new, r_old)  # a pair without usable samples keeps its ratio

    r = ratios.to(f64)
    free = fit(r)
    if refine_ratios:
        active = torch.ones(b, dtype=torch.bool, device=dev)
        g_old = _poly_eval(free, z, order)  # (BC, P, N)
        for _ in range(max_iter):
            r_new = update(free, r)
            free_new = fit(r_new)
            g_new = _poly_eval(free_new, z, order)
            d_r = (r_new / r - 1.0).abs().amax(dim=1)  # (B,)
            d_g = (g_new - g_old).abs().reshape(b, -1).amax(dim=1)  # (B,)
            keep = active.repeat_interleave(c).unsqueeze(-1)  # (BC, 1)
            r = torch.where(active.unsqueeze(-1), r_new, r)
            free = torch.where(keep, free_new, free)
            g_old = torch.where(keep.unsqueeze(-1), g_new, g_old)
            if tol > 0:
                active = active & ~((d_r < tol) & (d_g < tol))
                if not bool(active.any()):  # host sync (early stopping)
                    break
    last = 1.0 - free.sum(dim=-1, keepdim=True)
    coeffs = torch.cat([torch.zeros(bc, 1, dtype=f64, device=dev), free, last], dim=-1).reshape(b, c, order + 1)
    return coeffs.to(samples.dtype), r.to(ratios.dtype)


def _check_args(order, samples, max_iter, tol, refine_ratios, ratio_update, levels) -> None:
    _check_solver_args(order, max_iter, tol, refine_ratios, ratio_update)
    check_int(samples, "samples", minimum=1)
    check_int(levels, "levels", minimum=3)


def calibrate_mitsunaga_nayar(
    images: torch.Tensor,
    exposure: torch.Tensor,
    *,
    order: int = 3,
    samples: int = 1000,
    max_iter: int = 20,
    tol: float = 1e-6,
    refine_ratios: bool = False,
    ratio_update: str = "lstsq",
    levels: int = 256,
) -> torch.Tensor:
    """Recover the inverse camera response of each stack and channel (Mitsunaga & Nayar 1999).

    ``(B, N, C, H, W), (B, N) -> (B, C, L)``: inverse response ``g`` at levels ``z_i = i / (L - 1)``, normalised to
    ``g(z_mid) = 1``, ``z_mid = (L // 2) / (L - 1)`` like :func:`~torchhdr.calibration.debevec.calibrate_debevec`
    and :func:`~torchhdr.calibration.robertson.calibrate_robertson`, so the ops are interchangeable.

    Steps: the frames are sorted by exposure; about ``samples`` pixels on a regular grid
    (:func:`~torchhdr.calibration.sampling.sample_grid`) are read; the initial ratios of consecutive exposures are
    ``e_q / e_{q+1}`` from ``exposure`` (a rough estimate suffices with ``refine_ratios``);
    :func:`solve_mitsunaga_nayar` fits the order-``K`` polynomial (``g(0) = 0``, ``g(1) = 1``) and refines the
    ratios; the polynomial is sampled on ``L`` levels, projected to a non-decreasing curve
    (:func:`~torchhdr.calibration.models.project_monotone`) and divided by its value at ``z_mid``.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``),
            ``N >= 2``.
        exposure: exposure times ``(B, N)`` in seconds (relative values allowed), positive and distinct per stack.
        order: polynomial order ``K >= 1``.
        samples: requested number of grid samples (>= 1; see :func:`~torchhdr.calibration.sampling.grid_points`).
        max_iter: maximum number of refinement iterations (>= 1).
        tol: convergence tolerance on the relative ratio change and the curve change (>= 0; 0: run ``max_iter``).
        refine_ratios: refine the exposure ratios (True) or keep those of ``exposure`` (False, the default:
            refinement walks along the exponential ambiguity (g, R) -> (g^gamma, R^gamma), and on the real memorial
            stack with its true times it moved the curve from 0.029 to 0.13 inverse-CRF RMSE away from Debevec's;
            use it when the exposure times are only rough).
        ratio_update: ``"lstsq"`` or ``"mean"`` (the paper's), see :func:`solve_mitsunaga_nayar`.
        levels: LUT size ``L`` (>= 3); 256 for 8-bit data.

    Returns:
        inverse response LUT ``(B, C, L)``, non-decreasing, dtype and device of ``images``.

    Raises:
        ShapeError: ``images`` not ``(B, N, C, H, W)`` or ``N < 2``.
        DTypeError: non-float images.
        ValueRangeError: images outside [0, 1] or not finite; too few well-exposed sample pairs; a curve that is 0
            at ``z_mid`` (cannot be normalised).
        ExposureError: exposure missing, of the wrong shape, not positive or not distinct.
        DeviceError: images and exposure on different devices.
        ConfigError: bad keyword argument (e.g. ``order < 1``, a grid denser than the image).

    References:
        T. Mitsunaga and S. K. Nayar, "Radiometric Self Calibration", CVPR 1999; seed 002 (O. Gallo and P. Sen,
        "Stack-Based Algorithms for HDR Capture and Reconstruction"), eq. 3.5-3.6.

    Example:
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2, 0, 64).reshape(1, 1, 1, 8, 8).expand(1, 3, 3, 8, 8)
        >>> stack = (scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).sqrt()
        >>> lut = calibrate_mitsunaga_nayar(stack, t, order=2, samples=64, levels=32)
        >>> lut.shape, bool((lut.diff(dim=-1) >= 0).all())
        (torch.Size([1, 3, 32]), True)
    """
    _check_args(order, samples, max_iter, tol, refine_ratios, ratio_update, levels)
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n, c = images.shape[:3]
    if n < 2:
        raise ShapeError(f"images: expected at least 2 exposures (N >= 2) to calibrate, got shape {tuple(images.shape)}")
    check_exposure(exposure, b, n, distinct=True)
    check_same_device("images", images, "exposure", exposure)
    if b * c == 0:
        return images.new_zeros(b, c, levels)
    t, order_idx = exposure.to(torch.float64).sort(dim=1)  # (B, N) ascending
    z = gather_samples(images, sample_grid(images, samples=samples)).to(torch.float64)  # (B, P, N, C)
    z = torch.gather(z, 2, order_idx.reshape(b, 1, n, 1).expand_as(z))
    ratios = t[:, :-1] / t[:, 1:]
    coeffs, _ = solve_mitsunaga_nayar(
        z, ratios, order=order, max_iter=max_iter, tol=tol, refine_ratios=refine_ratios, ratio_update=ratio_update
    )
    lut = project_monotone(polynomial_lut(coeffs, levels=levels))
    mid = levels // 2
    ref = lut[..., mid : mid + 1]
    if bool((ref <= torch.finfo(lut.dtype).tiny).any()):
        raise ValueRangeError(
            f"images: expected a recovered response > 0 at the mid level {mid} of {levels} (to normalise "
            f"g(z_mid) = 1), got g(z_mid) = 0 in some stack/channel; the data do not constrain the curve"
        )
    return (lut / ref).to(images.dtype)


@register_op(
    "calibration.mitsunaga_nayar",
    inputs=("images", "exposure"),
    outputs=("response",),
    function=calibrate_mitsunaga_nayar,
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class CalibrateMitsunagaNayar(HDROp):
    """Mitsunaga & Nayar (1999) radiometric self-calibration: stack + (rough) exposure times -> inverse response.

    ``(B, N, C, H, W), (B, N) -> (B, C, L)``; see :func:`calibrate_mitsunaga_nayar` for the arguments.

    Example:
        >>> op = CalibrateMitsunagaNayar(order=2, samples=64, levels=32)
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2, 0, 64).reshape(1, 1, 1, 8, 8).expand(1, 3, 3, 8, 8)
        >>> op((scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).sqrt(), t).shape
        torch.Size([1, 3, 32])
    """

    def __init__(
        self,
        *,
        order: int = 3,
        samples: int = 1000,
        max_iter: int = 20,
        tol: float = 1e-6,
        refine_ratios: bool = False,
        ratio_update: str = "lstsq",
        levels: int = 256,
    ) -> None:
        super().__init__()
        _check_args(order, samples, max_iter, tol, refine_ratios, ratio_update, levels)
        self._store_config(
            order=order,
            samples=samples,
            max_iter=max_iter,
            tol=float(tol),
            refine_ratios=refine_ratios,
            ratio_update=ratio_update,
            levels=levels,
        )

    def forward(self, images: torch.Tensor, exposure: torch.Tensor) -> torch.Tensor:
        return calibrate_mitsunaga_nayar(images, exposure, **self.get_config())
