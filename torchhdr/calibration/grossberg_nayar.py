"""Camera response from intensity mapping functions with the EMoR prior (Grossberg & Nayar 2003, 2004).

For two exposures ``t_q < t_{q+1}`` of a static scene, the intensity mapping function (IMF) ``tau_q`` sends the
value ``z = f(t_q E)`` a scene point takes in the shorter frame to the value ``tau_q(z) = f(t_{q+1} E)`` it takes in
the longer one. With the inverse response ``g = f^{-1}`` (seed 001, eq. 1; seed 002, section 3.3.1)

    g(tau_q(z)) = k_q g(z),        k_q = t_{q+1} / t_q,

for every level ``z`` (and the same with the roles swapped, ``k = 1 / k_q``). Grossberg & Nayar (2003) show that
``tau_q`` follows from the two frames' histograms alone (histogram specification,
:func:`torchhdr.imf.match_histograms`), so no pixel correspondences are needed.

The IMF equations alone are ill-posed: they are homogeneous in ``g``, and when all exposure ratios are powers of
one ``k`` (the usual bracketing) every ``g~ = g p(log_k g)`` with a 1-periodic ``p`` satisfies them too (the
"fractal" ambiguity of Grossberg & Nayar 2003). A free curve (a polynomial with ``g(1) = 1``, tried first) collapsed
on real histograms. Following Grossberg & Nayar (2004), ``g`` is restricted to the inverse EMoR model

    g = g0 + sum_{m=1}^{M} c_m hinv_m,        g0(0) = 0, g0(1) = 1, hinv_m(0) = hinv_m(1) = 0,

(the mean inverse response of the DoRF database and its first ``M`` principal components, read with
:func:`torchhdr.io.read_invemor`), which is linear in ``c``. Two choices matter on real data (measured on DoRF
curves and on the memorial stack, see the tests):

* Scale-free least squares. Pinning ``g(1) = 1`` and minimising the plain residual ``sum w (g(tau) - k g(z))^2``
  biases ``g`` toward 0 inside the used range (the residual shrinks with ``g``; the pinned end point is never
  observed). Here ``g = a g0 + H c`` with a free scale ``a`` and the residual energy is measured relative to the
  energy of the equations' terms, ``x^T S x / x^T N x`` with ``x = (a, c)``: a generalised symmetric eigenproblem
  of size ``M + 1`` per stack and channel (smallest eigenvector), solved batched in float64. Then ``c <- c / a``.
* A prior toward the mean curve: ``smoothness * mean_z ((H c)''(z))^2`` (roughness of the deviation from ``g0``,
  which grows with the order of the principal component) and an optional ridge ``ridge * ||c||^2``.

The curve is finally projected onto non-decreasing curves (:func:`~torchhdr.calibration.models.project_monotone`).
"""

from __future__ import annotations

import os
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import torch

from ..core.checks import (
    check_exposure,
    check_float,
    check_frames,
    check_int,
    check_mask,
    check_ndim,
    check_positive,
    check_probability,
    check_same_device,
    check_values,
)
from ..core.numerics import codes_to_float
from ..core.errors import ConfigError, ShapeError, ValueRangeError
from ..core.registry import HDROp, register_op
from ..imf.histogram import level_histograms, match_histograms
from .models import project_monotone

if TYPE_CHECKING:  # only the type: the functions take tensors, never read files
    from ..io.emor import InvEMoRBasis

__all__ = [
    "CalibrateGrossbergNayar",
    "calibrate_grossberg_nayar",
    "grossberg_nayar_imfs",
    "invemor_lut",
    "solve_grossberg_nayar",
]


# ---------------------------------------------------------------------------------------------------------- basis


def _basis_tensors(basis: Any, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(B (K,), g0 (K,), hinv (M, K))`` of an inverse EMoR basis, checked, as float64 (device of ``like``)."""
    if basis is None:
        raise ConfigError(
            "basis: expected the inverse EMoR basis (an InvEMoRBasis from torchhdr.io.read_invemor('invemor.txt'), "
            "or the file's path when building the module CalibrateGrossbergNayar), got None"
        )
    if isinstance(basis, (str, os.PathLike)):
        raise ConfigError(
            f"basis: the function takes the basis tensors, not a path (got {os.fspath(basis)!r}); pass "
            f"torchhdr.io.read_invemor(path), or give the path to the module CalibrateGrossbergNayar"
        )
    tensors = [getattr(basis, name, None) for name in ("B", "g0", "hinv")]
    if not all(isinstance(t, torch.Tensor) for t in tensors):
        hint = " (the forward EMoR basis; this op needs the inverse one, read_invemor)" if hasattr(basis, "f0") else ""
        raise ConfigError(
            f"basis: expected an InvEMoRBasis with tensors B, g0, hinv (torchhdr.io.read_invemor), got "
            f"{type(basis).__name__}{hint}"
        )
    grid, g0, hinv = tensors
    for name, t in zip(("B", "g0", "hinv"), tensors):
        check_float(t, f"basis.{name}")
        check_same_device("images", like, f"basis.{name}", t)
    if grid.dim() != 1 or grid.shape[0] < 2 or g0.shape != grid.shape or hinv.dim() != 2 or hinv.shape[-1] != grid.shape[0]:
        raise ShapeError(
            f"basis: expected B (K,), g0 (K,), hinv (M, K) with K >= 2, got {tuple(grid.shape)}, {tuple(g0.shape)}, "
            f"{tuple(hinv.shape)}"
        )
    f64 = torch.float64
    return grid.to(f64), g0.to(f64), hinv.to(f64)


def _eval_basis(x: torch.Tensor, grid: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """Piecewise-linear evaluation of the rows of ``table (R, K)`` sampled on ``grid (K,)`` at ``x (...)``.

    Returns ``(..., R)``; ``x`` is clamped to the grid's range.
    """
    k = grid.shape[0]
    xc = x.clamp(grid[0], grid[-1]).reshape(-1).contiguous()
    idx = torch.searchsorted(grid.contiguous(), xc, right=True).clamp(1, k - 1)
    x0, x1 = grid[idx - 1], grid[idx]
    t = ((xc - x0) / (x1 - x0)).clamp(0.0, 1.0).unsqueeze(-1)  # (Q, 1)
    out = table[:, idx - 1].T * (1.0 - t) + table[:, idx].T * t  # (Q, R)
    return out.reshape(*x.shape, table.shape[0])


def invemor_lut(coeffs: torch.Tensor, basis: InvEMoRBasis, *, levels: int = 256) -> torch.Tensor:
    """Inverse EMoR response ``g = g0 + sum_m c_m hinv_m`` sampled on the levels ``z_i = i / (L - 1)``.

    ``(B, C, M) -> (B, C, L)``: the first ``M`` inverse basis functions, linear interpolation on the basis grid
    ``B``. Linear (hence differentiable) in ``coeffs``; not projected onto monotone curves.

    Args:
        coeffs: ``(B, C, M)`` coefficients, ``0 <= M <= basis.hinv.shape[0]`` (25 for the published basis).
        basis: :class:`torchhdr.io.emor.InvEMoRBasis` from :func:`torchhdr.io.read_invemor` (tensors on the
            device of ``coeffs``; the function reads no files).
        levels: number of LUT levels ``L >= 2``.

    Returns:
        ``(B, C, L)`` in the dtype of ``coeffs``; ``g(0) = 0`` and ``g(1) = 1`` for the published basis.

    Raises:
        DTypeError / ShapeError / ValueRangeError: bad coeffs (not ``(B, C, M)``, too many, non-finite) or basis.
        ConfigError: not an inverse EMoR basis, bad ``levels``. DeviceError: basis on another device.

    References:
        M. D. Grossberg and S. K. Nayar, "Modeling the Space of Camera Response Functions", IEEE TPAMI 26(10),
        2004 (EMoR and its inverse basis).

    Example:
        >>> from torchhdr.io.emor import InvEMoRBasis  # real basis: torchhdr.io.read_invemor("invemor.txt")
        >>> grid = torch.linspace(0, 1, 5, dtype=torch.float64)
        >>> basis = InvEMoRBasis(grid, grid**2, torch.sin(torch.pi * grid).unsqueeze(0))
        >>> invemor_lut(torch.tensor([[[0.5]]], dtype=torch.float64), basis, levels=3).tolist()
        [[[0.0, 0.75, 1.0]]]
    """
    levels = check_int(levels, "levels", minimum=2)
    check_float(coeffs, "coeffs")
    check_ndim(coeffs, 3, "coeffs", "(B, C, M)")
    grid, g0, hinv = _basis_tensors(basis, coeffs)
    if coeffs.shape[-1] > hinv.shape[0]:
        raise ShapeError(
            f"coeffs: expected (B, C, M) with M <= {hinv.shape[0]} basis functions, got {tuple(coeffs.shape)}"
        )
    check_values(coeffs, "coeffs")
    m = coeffs.shape[-1]
    z = torch.linspace(0.0, 1.0, levels, dtype=torch.float64, device=coeffs.device)
    table = _eval_basis(z, grid, torch.cat([g0.unsqueeze(0), hinv[:m]]))  # (L, 1 + M)
    g = table[:, 0] + coeffs.to(torch.float64) @ table[:, 1:].T
    return g.to(coeffs.dtype)


# ---------------------------------------------------------------------------------------------------------- IMFs


def _check_imf_args(levels: object, low: object, high: object) -> tuple[int, float, float]:
    levels = check_int(levels, "levels", minimum=3)
    lo = check_probability(low, "low")
    hi = check_probability(high, "high")
    if not lo < hi:
        raise ConfigError(f"low, high: expected low < high, got low={low!r}, high={high!r}")
    return levels, lo, hi


def grossberg_nayar_imfs(
    images: torch.Tensor,
    exposure: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    levels: int = 256,
    low: float = 0.02,
    high: float = 0.98,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """IMF equations ``g(tau_p(z)) = k_p g(z)`` between exposure-adjacent frames, from histograms only.

    ``(B, N, C, H, W), (B, N)[, mask (B, N, 1, H, W)] -> z, tau (B, P, C, L), k (B, P), weight (B, P, C, L)`` with
    ``P = 2 (N - 1)``. The frames are sorted by exposure; for each pair of exposure-adjacent frames ``q, q + 1``
    (``t_q < t_{q+1}``) row ``q`` is the forward IMF from the shorter frame's levels to the longer frame's values
    (``k = t_{q+1} / t_q > 1``) and row ``N - 1 + q`` the backward IMF (``k = t_q / t_{q+1}``), both by histogram
    specification (:func:`~torchhdr.imf.match_histograms`). ``z`` is the level grid ``z_i = i / (L - 1)``. The
    weight of level ``z`` is the number of source pixels at that level when ``z`` and ``tau(z)`` both lie in the
    open interval ``(low, high)`` (under-exposed and saturated levels give no equation), else 0.

    With ``mask`` a pixel counts for a pair only where it is valid in both frames (as in
    :func:`~torchhdr.imf.imf_histogram`), e.g. to leave out moving objects or frame borders that do not show the
    scene; this uses pixel positions (the frames must then be aligned where the mask is True).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``),
            ``N >= 2``, frames in any order.
        exposure: exposure times ``(B, N)``, positive and distinct per stack.
        mask: optional bool ``(B, N, 1, H, W)`` (or broadcastable to ``(B, N, C, H, W)``), True = valid.
        levels: number of levels ``L >= 3``.
        low, high: usable value range, ``0 <= low < high <= 1``.

    Returns:
        ``(z, tau, k, weight)``, float64 on the device of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack or mask, ``N < 2``. ExposureError: bad exposure
        times. DeviceError: inputs on different devices. ConfigError: bad keyword argument.

    References:
        M. D. Grossberg and S. K. Nayar, "Determining the camera response from images: What is knowable?",
        IEEE TPAMI 25(11), 2003; seed 001 (eq. 1, IMFs by histogram specification), seed 002 (3.3.1, eq. 3.12).

    Example:
        >>> t = torch.tensor([[1.0, 2.0]])
        >>> x = torch.linspace(0, 0.5, 64).reshape(1, 1, 1, 8, 8)
        >>> z, tau, k, w = grossberg_nayar_imfs(torch.cat([x, 2 * x], dim=1), t)
        >>> tau.shape, k.tolist()
        (torch.Size([1, 2, 1, 256]), [[2.0, 0.5]])
    """
    levels, low, high = _check_imf_args(levels, low, high)
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n = images.shape[:2]
    if n < 2:
        raise ShapeError(f"images: expected at least 2 exposures (N >= 2) to calibrate, got shape {tuple(images.shape)}")
    check_exposure(exposure, b, n, distinct=True)
    check_same_device("images", images, "exposure", exposure)
    f64, dev = torch.float64, images.device
    t, order = exposure.to(f64).sort(dim=1)  # (B, N) ascending
    if mask is None:
        hist = level_histograms(images, levels=levels).to(f64)  # (B, N, C, L)
        hist = torch.gather(hist, 1, order.reshape(b, n, 1, 1).expand_as(hist))
        short, long_ = hist[:, :-1], hist[:, 1:]  # (B, N - 1, C, L)
    else:
        check_mask(mask, images.shape)
        check_same_device("images", images, "mask", mask)
        m = mask.expand(b, n, *mask.shape[2:])
        m = torch.gather(m, 1, order.reshape(b, n, 1, 1, 1).expand_as(m))
        x = torch.gather(images, 1, order.reshape(b, n, 1, 1, 1).expand_as(images))
        pair = m[:, :-1] & m[:, 1:]  # valid in both frames of the pair
        short = level_histograms(x[:, :-1], pair, levels=levels).to(f64)
        long_ = level_histograms(x[:, 1:], pair, levels=levels).to(f64)
    src = torch.cat([short, long_], dim=1)  # (B, P, C, L)
    dst = torch.cat([long_, short], dim=1)
    tau = match_histograms(src, dst)
    ratio = t[:, 1:] / t[:, :-1]  # (B, N - 1), > 1
    k = torch.cat([ratio, 1.0 / ratio], dim=1)  # (B, P)
    z = torch.linspace(0.0, 1.0, levels, dtype=f64, device=dev).expand_as(tau)
    usable = (src > 0) & (z > low) & (z < high) & (tau > low) & (tau < high)
    weight = torch.where(usable, src, torch.zeros_like(src))
    return z, tau, k, weight


# ---------------------------------------------------------------------------------------------------------- solver


def _check_prior(coefficients: object, smoothness: object, ridge: object) -> tuple[int, float, float]:
    m = check_int(coefficients, "coefficients", minimum=1)
    return m, check_positive(smoothness, "smoothness", allow_zero=True), check_positive(ridge, "ridge", allow_zero=True)


def solve_grossberg_nayar(
    z: torch.Tensor,
    tau: torch.Tensor,
    k: torch.Tensor,
    weight: torch.Tensor,
    basis: InvEMoRBasis,
    *,
    coefficients: int = 11,
    smoothness: float = 1e-9,
    ridge: float = 0.0,
) -> torch.Tensor:
    """Scale-free weighted least-squares inverse-EMoR coefficients of the equations ``g(tau) = k g(z)`` (batched).

    ``z, tau (B, P, C, L), k (B, P), weight (B, P, C, L) -> coeffs (B, C, M)`` (float64). With
    ``g = a g0 + H c`` (free scale ``a``) every equation is linear and homogeneous in ``x = (a, c)``:
    ``r = [g0, H](tau) x - k [g0, H](z) x``. Per stack and channel this minimises

        (sum w r^2 + smoothness * mean_z ((H c)''(z))^2 + ridge * ||c||^2) / sum w (k g(z))^2

    (a Rayleigh quotient ``x^T S x / x^T N x``: the smallest generalised eigenvector, by a Cholesky factor of ``N``
    and :func:`torch.linalg.eigh`), and returns ``c / a``, the coefficients of ``g0 + H c`` with ``g(1) = 1``.
    ``(H c)''`` is the second difference on the ``L`` levels (in ``1 / z^2`` units). A stack and channel without
    any weight gives a meaningless result, one whose normalisation ``N`` is singular NaN; the caller checks.

    Args:
        z: source values in [0, 1] of each equation (e.g. the level grid).
        tau: mapped values in [0, 1] (intensity mapping functions), same shape.
        k: exposure ratio of each of the ``P`` IMFs (``g(tau) = k g(z)``), finite and > 0.
        weight: non-negative weight of each equation (0 = unused), same shape as ``tau``.
        basis: :class:`torchhdr.io.emor.InvEMoRBasis` (tensors on the device of ``tau``).
        coefficients: number ``M`` of basis functions, ``1 <= M <= basis.hinv.shape[0]``.
        smoothness: weight (>= 0) of the roughness of the deviation ``H c`` from the mean curve.
        ridge: weight (>= 0) of ``||c||^2`` (pull toward the mean curve ``g0``).

    Returns:
        ``(B, C, M)`` float64 coefficients; :func:`invemor_lut` turns them into a LUT.

    Raises:
        ShapeError: inconsistent shapes. ValueRangeError: non-finite or negative weights, non-positive ratios.
        ConfigError: bad ``coefficients`` / ``smoothness`` / ``ridge`` / basis. DeviceError: basis on another
        device.

    References:
        Grossberg & Nayar, TPAMI 2003 (least squares on the IMF equations) and TPAMI 2004 (EMoR model).

    Example:
        >>> from torchhdr.io.emor import InvEMoRBasis
        >>> grid = torch.linspace(0, 1, 101, dtype=torch.float64)
        >>> basis = InvEMoRBasis(grid, grid, (grid**2 - grid).unsqueeze(0))  # g = z + c (z^2 - z)
        >>> z = torch.linspace(0.1, 0.6, 50, dtype=torch.float64).reshape(1, 1, 1, 50)
        >>> tau = (2 * z**2).sqrt()  # the IMF of g = z^2 for k = 2
        >>> c = solve_grossberg_nayar(z, tau, torch.tensor([[2.0]]), torch.ones_like(z), basis, coefficients=1,
        ...                          smoothness=0.0)
        >>> round(c.item(), 3)
        1.0
    """
    m, smooth, lam = _check_prior(coefficients, smoothness, ridge)
    if tau.dim() != 4 or z.shape != tau.shape or weight.shape != tau.shape:
        raise ShapeError(
            f"z, tau, weight: expected one shape (B, P, C, L), got {tuple(z.shape)}, {tuple(tau.shape)}, "
            f"{tuple(weight.shape)}"
        )
    b, p, c, n_lev = tau.shape
    if not isinstance(k, torch.Tensor) or tuple(k.shape) != (b, p):
        raise ShapeError(f"k: expected a (B, P) = ({b}, {p}) tensor of exposure ratios, got {getattr(k, 'shape', k)}")
    if n_lev < 3:
        raise ShapeError(f"tau: expected L >= 3 levels, got {tuple(tau.shape)}")
    grid, g0, hinv = _basis_tensors(basis, tau)
    if m > hinv.shape[0]:
        raise ConfigError(f"coefficients: expected 1 .. {hinv.shape[0]} (basis functions in the basis), got {m}")
    check_values(weight, "weight", 0.0)
    if k.numel() and not bool((torch.isfinite(k) & (k > 0)).all()):
        raise ValueRangeError(f"k: expected finite exposure ratios > 0, got {k.tolist()}")
    f64, dev = torch.float64, tau.device
    table = torch.cat([g0.unsqueeze(0), hinv[:m]])  # (1 + M, K)
    kz = k.to(f64).reshape(b, p, 1, 1, 1) * _eval_basis(z.to(f64), grid, table)  # (B, P, C, L, 1 + M)
    rows = _eval_basis(tau.to(f64), grid, table) - kz
    w = weight.to(f64)
    total = w.sum(dim=(1, 3))  # (B, C)
    w = w / torch.where(total > 0, total, torch.ones_like(total)).reshape(b, 1, c, 1)
    s_mat = torch.einsum("bpcl,bpclm,bpcln->bcmn", w, rows, rows)  # (B, C, 1 + M, 1 + M)
    n_mat = torch.einsum("bpcl,bpclm,bpcln->bcmn", w, kz, kz)
    # prior on c: roughness of the deviation from the mean curve, mean over the levels, and a ridge
    hl = _eval_basis(torch.linspace(0.0, 1.0, n_lev, dtype=f64, device=dev), grid, hinv[:m])  # (L, M)
    d2 = (hl[2:] - 2.0 * hl[1:-1] + hl[:-2]) * float(n_lev - 1) ** 2
    prior = torch.zeros(m + 1, m + 1, dtype=f64, device=dev)
    prior[1:, 1:] = smooth * (d2.T @ d2) / (n_lev - 2) + lam * torch.eye(m, dtype=f64, device=dev)
    s_mat = s_mat + prior
    eye = torch.eye(m + 1, dtype=f64, device=dev)
    # a relative jitter keeps N positive definite when the data leave a direction unobserved
    scale = n_mat.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(torch.finfo(f64).tiny)[..., None, None]
    n_mat = n_mat + 1e-12 * scale * eye
    chol, info = torch.linalg.cholesky_ex(n_mat)
    failed = (info != 0).unsqueeze(-1)  # (B, C, 1): no usable normalisation -> NaN result, no exception
    chol = torch.where(failed.unsqueeze(-1), eye, chol)
    inv = torch.linalg.solve_triangular(chol, eye.expand_as(n_mat), upper=False)  # L^{-1}
    sym = inv @ s_mat @ inv.transpose(-1, -2)
    _, vec = torch.linalg.eigh(0.5 * (sym + sym.transpose(-1, -2)))
    x = (inv.transpose(-1, -2) @ vec[..., :1]).squeeze(-1)  # (B, C, 1 + M)
    c_out = x[..., 1:] / x[..., :1]
    return torch.where(failed, torch.full_like(c_out, float("nan")), c_out)


# ---------------------------------------------------------------------------------------------------------- op


def _check_args(coefficients, smoothness, ridge, levels, low, high) -> None:
    _check_prior(coefficients, smoothness, ridge)
    _check_imf_args(levels, low, high)


def calibrate_grossberg_nayar(
    images: torch.Tensor,
    exposure: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    basis: Any = None,
    coefficients: int = 11,
    smoothness: float = 1e-9,
    ridge: float = 0.0,
    levels: int = 256,
    low: float = 0.02,
    high: float = 0.98,
) -> torch.Tensor:
    """Recover the inverse camera response from intensity mapping functions with the EMoR prior (no correspondences).

    ``(B, N, C, H, W), (B, N)[, mask (B, N, 1, H, W)] -> (B, C, L)``: linear inverse response ``g`` at the levels
    ``z_i = i / (L - 1)``, normalised to ``g(z_mid) = 1``, ``z_mid = (L // 2) / (L - 1)``, like
    :func:`~torchhdr.calibration.debevec.calibrate_debevec` and the other calibration ops.

    1. Frames sorted by exposure; for each exposure-adjacent pair the forward and backward IMFs by histogram
       specification and their equations ``g(tau(z)) = k g(z)`` on the levels where ``z`` and ``tau(z)`` lie in
       ``(low, high)``, weighted by the level's pixel count (:func:`grossberg_nayar_imfs`).
    2. ``g`` in the inverse EMoR space (``g = g0 + sum_{m<=M} c_m hinv_m``, ``g(0) = 0``, ``g(1) = 1``): scale-free
       least squares with a prior toward the mean curve (:func:`solve_grossberg_nayar`), batched over stacks and
       channels. See the module docstring for why the plain pinned least squares is not used.
    3. The LUT (:func:`invemor_lut`) clamped at 0, projected onto non-decreasing curves
       (:func:`~torchhdr.calibration.models.project_monotone`) and divided by ``g(z_mid)``.

    Without ``mask`` the result depends on the images only through their histograms: any rearrangement of a frame's
    pixels (motion that keeps the histogram) leaves it unchanged. Content that is not scene (e.g. constant bars or
    borders of varying size) shifts the histograms and biases the curve: crop it or mask it out. Memory
    ``O(B N C L M)``. Host syncs: the value checks and two checks that every stack and channel was solvable.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``),
            ``N >= 2``, frames in any order.
        exposure: exposure times ``(B, N)`` in seconds (or relative), positive and distinct per stack.
        mask: optional bool ``(B, N, 1, H, W)``, True = valid; a pixel counts for a pair of frames where it is valid
            in both (see :func:`grossberg_nayar_imfs`).
        basis: inverse EMoR basis, :class:`torchhdr.io.emor.InvEMoRBasis` from
            ``torchhdr.io.read_invemor(".../invemor.txt")`` with tensors on the device of ``images``; required (the
            function reads no files; the module also takes the file's path).
        coefficients: number ``M`` of inverse EMoR basis functions, ``1 <= M <= 25`` (published basis).
        smoothness: weight (>= 0) of the roughness prior on the deviation from the mean curve.
        ridge: weight (>= 0) of ``||c||^2`` (equation weights are normalised to sum 1 per stack and channel).
        levels: number of LUT levels ``L >= 3`` (256 for 8-bit data); values are binned to the nearest level.
        low, high: levels ``z`` and ``tau(z)`` outside ``(low, high)`` give no equation.

    Returns:
        inverse response LUT ``(B, C, L)``, non-decreasing, ``g(0) = 0``, dtype and device of ``images``.

    Raises:
        ShapeError: ``images`` not ``(B, N, C, H, W)`` or ``N < 2``; bad basis or mask shapes.
        DTypeError: non-float images, non-bool mask.
        ValueRangeError: images outside [0, 1] or not finite; a stack and channel without usable equations (all
            frames saturated or black, exposures too far apart to overlap); a degenerate fit (not finite or 0 at
            ``z_mid``).
        ExposureError: exposure missing, of the wrong shape, not positive or not distinct.
        DeviceError: images, exposure, mask and basis on different devices.
        ConfigError: bad keyword argument (``coefficients`` outside ``1 .. M_basis``, no basis, ...).

    References:
        M. D. Grossberg and S. K. Nayar, "Determining the camera response from images: What is knowable?",
        IEEE TPAMI 25(11), 2003 (IMFs from histograms, response from IMFs, ambiguities); "Modeling the Space of
        Camera Response Functions", IEEE TPAMI 26(10), 2004 (EMoR); seed 001 (eq. 1, section 3), seed 002
        (section 3.3.1).

    Example:
        >>> from torchhdr.io.emor import InvEMoRBasis  # real basis: torchhdr.io.read_invemor("invemor.txt")
        >>> grid = torch.linspace(0, 1, 101, dtype=torch.float64)
        >>> basis = InvEMoRBasis(grid, grid**2, (grid**3 - grid**2).unsqueeze(0))
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2, 0, 4096).reshape(1, 1, 1, 64, 64).expand(1, 3, 3, 64, 64)
        >>> stack = ((scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).sqrt() * 255).round() / 255
        >>> lut = calibrate_grossberg_nayar(stack, t, basis=basis, coefficients=1)
        >>> lut.shape, bool((lut.diff(dim=-1) >= 0).all())
        (torch.Size([1, 3, 256]), True)
    """
    _check_args(coefficients, smoothness, ridge, levels, low, high)
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, c = images.shape[0], images.shape[2]
    _, _, hinv = _basis_tensors(basis, images)
    if coefficients > hinv.shape[0]:
        raise ConfigError(
            f"coefficients: expected 1 .. {hinv.shape[0]} (basis functions in the basis), got {coefficients}"
        )
    z, tau, k, weight = grossberg_nayar_imfs(images, exposure, mask, levels=levels, low=low, high=high)
    if b * c == 0:
        return images.new_zeros(b, c, levels)
    used = (weight > 0).sum(dim=(1, 3))  # (B, C)
    if not bool((used > 0).all()):  # host sync
        bad = (used == 0).nonzero().tolist()
        raise ValueRangeError(
            f"images: expected usable IMF equations (levels z and tau(z) in ({low}, {high}) in exposure-adjacent "
            f"frames) in every stack and channel, got none in (stack, channel) {bad}: frames all saturated or "
            f"black, or exposures too far apart to overlap"
        )
    coeffs = solve_grossberg_nayar(
        z, tau, k, weight, basis, coefficients=coefficients, smoothness=smoothness, ridge=ridge
    )
    mid = levels // 2
    if bool(torch.isfinite(coeffs).all()):  # host sync
        g = project_monotone(invemor_lut(coeffs, basis, levels=levels).clamp_min(0.0))
        g_mid = g[..., mid : mid + 1]
        ok = g_mid > torch.finfo(g.dtype).tiny
    else:
        ok = torch.isfinite(coeffs).all(dim=-1, keepdim=True)
    if not bool(ok.all()):  # host sync
        bad = (~ok[..., 0]).nonzero().tolist()
        raise ValueRangeError(
            f"images: expected a fitted response that is finite and > 0 at the mid level {mid} of {levels} (to "
            f"normalise g(z_mid) = 1), got a degenerate fit in (stack, channel) {bad}; the IMF equations do not "
            f"determine the curve (too few usable levels?)"
        )
    return (g / g_mid).to(images.dtype)


def _resolve_basis(basis: Any) -> Any:
    """The module's ``basis`` argument as an object with tensors ``B, g0, hinv`` (or None).

    A path is read here, once, at construction (``torchhdr.io.read_invemor``, imported lazily: the functional op
    never touches files).
    """
    if basis is None:
        return None
    if isinstance(basis, (str, os.PathLike)):
        from ..io.emor import read_invemor

        return read_invemor(basis)
    if not all(isinstance(getattr(basis, a, None), torch.Tensor) for a in ("B", "g0", "hinv")):
        hint = " (the forward EMoR basis; this op needs the inverse one, read_invemor)" if hasattr(basis, "f0") else ""
        raise ConfigError(
            f"basis: expected the path of invemor.txt or an InvEMoRBasis (torchhdr.io.read_invemor), got "
            f"{type(basis).__name__}{hint}"
        )
    return basis


@register_op(
    "calibration.grossberg_nayar",
    inputs=("images", "exposure"),
    outputs=("response",),
    function=calibrate_grossberg_nayar,
    optional_inputs=("mask",),
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class CalibrateGrossbergNayar(HDROp):
    """Grossberg & Nayar calibration from intensity mapping functions with the EMoR prior (no correspondences).

    ``(B, N, C, H, W), (B, N)[, mask] -> (B, C, L)``; see :func:`calibrate_grossberg_nayar` for the arguments.
    ``basis`` may also be the path of ``invemor.txt`` (what a YAML config gives): it is read once, when the module is
    built, with :func:`torchhdr.io.read_invemor`. The basis tensors are non-persistent buffers, so ``.to(device)``
    moves them. Built without a basis, the module raises ``ConfigError`` when called.

    Example:
        >>> from torchhdr.io.emor import InvEMoRBasis  # or CalibrateGrossbergNayar(basis=".../invemor.txt")
        >>> grid = torch.linspace(0, 1, 101, dtype=torch.float64)
        >>> op = CalibrateGrossbergNayar(basis=InvEMoRBasis(grid, grid**2, (grid**3 - grid**2).unsqueeze(0)),
        ...                              coefficients=1)
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> scene = torch.logspace(-2, 0, 4096).reshape(1, 1, 1, 64, 64).expand(1, 3, 3, 64, 64)
        >>> op((scene * t.reshape(1, 3, 1, 1, 1)).clamp(0, 1).sqrt(), t).shape
        torch.Size([1, 3, 256])
    """

    def __init__(
        self,
        *,
        basis: Any = None,
        coefficients: int = 11,
        smoothness: float = 1e-9,
        ridge: float = 0.0,
        levels: int = 256,
        low: float = 0.02,
        high: float = 0.98,
    ) -> None:
        super().__init__()
        _check_args(coefficients, smoothness, ridge, levels, low, high)
        resolved = _resolve_basis(basis)
        self._has_basis = resolved is not None
        if resolved is not None:
            grid, g0, hinv = _basis_tensors(resolved, resolved.B)
            if coefficients > hinv.shape[0]:
                raise ConfigError(
                    f"coefficients: expected 1 .. {hinv.shape[0]} (basis functions in the basis), got {coefficients}"
                )
            self.register_buffer("basis_grid", grid, persistent=False)
            self.register_buffer("basis_mean", g0, persistent=False)
            self.register_buffer("basis_functions", hinv, persistent=False)
        self._store_config(
            basis=basis,
            coefficients=coefficients,
            smoothness=float(smoothness),
            ridge=float(ridge),
            levels=levels,
            low=float(low),
            high=float(high),
        )

    def extra_repr(self) -> str:
        parts = []
        for key, value in self.get_config().items():
            if key == "basis" and value is not None and not isinstance(value, (str, os.PathLike)):
                m, kk = self.basis_functions.shape
                parts.append(f"basis=InvEMoRBasis(M={m}, K={kk})")
            else:
                parts.append(f"{key}={value!r}")
        return ", ".join(parts)

    def forward(
        self, images: torch.Tensor, exposure: torch.Tensor, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        cfg = self.get_config()
        if self._has_basis:
            cfg["basis"] = SimpleNamespace(B=self.basis_grid, g0=self.basis_mean, hinv=self.basis_functions)
        return calibrate_grossberg_nayar(images, exposure, mask, **cfg)
