"""Parametric camera response models that produce inverse response LUTs ``g`` of shape ``(B, C, L)``.

Each model is a small differentiable parametrisation (gradients flow to its parameters) whose output follows the
LUT convention of :mod:`torchhdr.calibration.response`: ``g`` sampled at ``z_i = i / (L - 1)``, normalised so that
``g(0) = 0`` and ``g(1) = 1``.

* gamma: ``g(z) = z^gamma`` (monotone by construction for ``gamma > 0``).
* polynomial (Mitsunaga & Nayar 1999): ``g(z) = sum_k c_k z^k`` normalised to ``g(0) = 0``, ``g(1) = 1``. Not
  monotone by construction; :func:`project_monotone` is the documented projection (``monotone=True``).
* EMoR (Grossberg & Nayar 2004): forward response ``f = f0 + sum_m c_m h_m`` on the irradiance grid ``E``, clipped
  to [0, 1] and made non-decreasing by a running maximum, and inverted by piecewise-linear interpolation onto the ``z`` grid.

References:
    T. Mitsunaga and S. K. Nayar, "Radiometric Self Calibration", CVPR 1999 (polynomial model, ``g(1) = 1``).
    M. D. Grossberg and S. K. Nayar, "Modeling the Space of Camera Response Functions", TPAMI 26(10), 2004 (EMoR).
    Seed 002 (HDR survey), eq. 3.5: Mitsunaga & Nayar's polynomial inverse CRF ``X = f^{-1}(Z) = sum_k c_k Z^k``;
    the text before it: Mann & Picard's (1995) gamma form ``Z = alpha + beta X^gamma``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from ..core.checks import (
    check_float,
    check_int,
    check_ndim,
    check_same_device,
    check_values,
)
from ..core.errors import ShapeError, ValueRangeError
from .debevec import isotonic_increasing

if TYPE_CHECKING:  # only the type: the functions take the tensors, never read files
    from ..io.emor import EMoRBasis

__all__ = [
    "emor_forward",
    "emor_lut",
    "fit_emor",
    "fit_polynomial",
    "gamma_lut",
    "polynomial_constrain",
    "polynomial_lut",
    "project_monotone",
]


def _levels(levels: int) -> int:
    return check_int(levels, "levels", minimum=2)


def _zgrid(levels: int, like: torch.Tensor) -> torch.Tensor:
    return torch.linspace(0.0, 1.0, levels, dtype=like.dtype, device=like.device)


def _check_lut(lut: torch.Tensor, name: str = "lut") -> torch.Tensor:
    check_float(lut, name)
    check_ndim(lut, 3, name, "(B, C, L)")
    if lut.shape[-1] < 2:
        raise ShapeError(f"{name}: expected (B, C, L) with L >= 2 levels, got {tuple(lut.shape)}")
    check_values(lut, name)
    return lut


def gamma_lut(gamma: torch.Tensor, *, levels: int = 256) -> torch.Tensor:
    """Gamma inverse response ``g(z) = z^gamma`` per batch item and channel.

    ``(B, C) -> (B, C, L)``. Differentiable in ``gamma`` (``d g / d gamma = z^gamma log z``, 0 at ``z = 0``).

    Args:
        gamma: ``(B, C)`` exponents, finite and > 0 (2.2 is close to sRGB).
        levels: number of LUT levels ``L >= 2``.

    Returns:
        ``(B, C, L)`` LUT, ``g(0) = 0``, ``g(1) = 1``, strictly increasing.

    Raises:
        DTypeError: non-float gamma. ShapeError: not 2-D. ValueRangeError: non-finite or non-positive gamma.
        ConfigError: bad ``levels``.

    References:
        S. Mann and R. W. Picard, 1995 (gamma form ``Z = alpha + beta X^gamma``, seed 002 before eq. 3.5).

    Example:
        >>> gamma_lut(torch.tensor([[2.0]]), levels=3)
        tensor([[[0.0000, 0.2500, 1.0000]]])
    """
    levels = _levels(levels)
    check_float(gamma, "gamma")
    check_ndim(gamma, 2, "gamma", "(B, C)")
    check_values(gamma, "gamma")
    if gamma.numel() and bool((gamma <= 0).any()):
        raise ValueRangeError(f"gamma: expected values > 0, got minimum {float(gamma.min()):.6g}")
    z = _zgrid(levels, gamma)
    log_z = torch.log(z.clamp_min(torch.finfo(z.dtype).tiny))
    g = torch.exp(gamma.unsqueeze(-1) * log_z)
    return torch.where(z > 0, g, torch.zeros_like(g))


def _check_coeffs(coeffs: torch.Tensor, minimum: int = 2) -> None:
    check_float(coeffs, "coeffs")
    check_ndim(coeffs, 3, "coeffs", "(B, C, K + 1) ascending powers")
    if coeffs.shape[-1] < minimum:
        raise ShapeError(f"coeffs: expected (B, C, K + 1) with K + 1 >= {minimum} coefficients, got {tuple(coeffs.shape)}")
    check_values(coeffs, "coeffs")


def _powers(z: torch.Tensor, n: int) -> torch.Tensor:
    """``(L,) -> (L, n)`` with columns ``z^0 .. z^(n-1)``."""
    return z.unsqueeze(-1) ** torch.arange(n, dtype=z.dtype, device=z.device)


def polynomial_constrain(coeffs: torch.Tensor) -> torch.Tensor:
    """Enforce Mitsunaga & Nayar's constraints ``g(0) = 0``, ``g(1) = 1`` exactly on polynomial coefficients.

    ``(B, C, K + 1) -> (B, C, K + 1)``: ``c_0 = 0`` and ``c_K = 1 - sum_{k=1}^{K-1} c_k``; the other coefficients
    are kept. Differentiable; the input is not modified.

    Args:
        coeffs: ``(B, C, K + 1)`` ascending-power coefficients, ``K >= 1``.

    Returns:
        constrained coefficients, same shape and dtype.

    Raises:
        DTypeError, ShapeError, ValueRangeError: non-float, not 3-D / fewer than 2 coefficients, non-finite.

    References:
        Mitsunaga & Nayar, "Radiometric Self Calibration", CVPR 1999 (``c_K = 1 - sum_{k<K} c_k``).

    Example:
        >>> polynomial_constrain(torch.tensor([[[0.3, 2.0, 0.5]]])).tolist()
        [[[0.0, 2.0, -1.0]]]
    """
    _check_coeffs(coeffs)
    mid = coeffs[..., 1:-1]
    last = 1.0 - mid.sum(dim=-1, keepdim=True)
    return torch.cat([torch.zeros_like(coeffs[..., :1]), mid, last], dim=-1)


def project_monotone(lut: torch.Tensor) -> torch.Tensor:
    """Least-squares projection of a LUT onto non-decreasing curves (isotonic regression along ``L``).

    ``(B, C, L) -> (B, C, L)``; a non-decreasing LUT comes back unchanged (up to round-off). Uses
    :func:`torchhdr.calibration.debevec.isotonic_increasing` (exact isotonic regression by the min-max formula,
    ``O(L^2)`` memory per curve).

    Args:
        lut: ``(B, C, L)`` LUT, finite.

    Returns:
        non-decreasing LUT, same shape and dtype.

    Raises:
        DTypeError, ShapeError, ValueRangeError: non-float, not 3-D, non-finite.

    Example:
        >>> project_monotone(torch.tensor([[[0.0, 0.6, 0.4, 1.0]]]))
        tensor([[[0.0000, 0.5000, 0.5000, 1.0000]]])
    """
    _check_lut(lut)
    return isotonic_increasing(lut)


def polynomial_lut(coeffs: torch.Tensor, *, levels: int = 256, monotone: bool = False) -> torch.Tensor:
    """Polynomial inverse response (Mitsunaga & Nayar) ``g(z) = sum_k c_k z^k``, normalised to ``g(0)=0, g(1)=1``.

    ``(B, C, K + 1) -> (B, C, L)``. The normalisation is ``(p(z) - p(0)) / (p(1) - p(0))``, so coefficients that
    already satisfy the constraints (:func:`polynomial_constrain`) give ``p`` itself. Differentiable in ``coeffs``.

    Args:
        coeffs: ``(B, C, K + 1)`` ascending-power coefficients (``K >= 1``), with ``p(1) != p(0)``.
        levels: number of LUT levels ``L >= 2``.
        monotone: if True, apply :func:`project_monotone` (a polynomial is not monotone by construction).

    Returns:
        ``(B, C, L)`` LUT with ``g(0) = 0`` and ``g(1) = 1``.

    Raises:
        DTypeError, ShapeError: non-float or not ``(B, C, K + 1)``. ValueRangeError: non-finite coefficients or
        ``|p(1) - p(0)|`` below the dtype's tiny (cannot be normalised). ConfigError: bad ``levels``.

    References:
        Mitsunaga & Nayar, CVPR 1999 (polynomial inverse response, constraint ``g(1) = 1``); seed 002 eq. 3.5.

    Example:
        >>> polynomial_lut(torch.tensor([[[0.0, 0.5, 0.5]]]), levels=3)
        tensor([[[0.0000, 0.3750, 1.0000]]])
    """
    levels = _levels(levels)
    _check_coeffs(coeffs)
    z = _zgrid(levels, coeffs)
    p = coeffs @ _powers(z, coeffs.shape[-1]).T  # (B, C, L)
    span = coeffs[..., 1:].sum(dim=-1, keepdim=True)  # p(1) - p(0)
    if span.numel() and bool((span.abs() <= torch.finfo(span.dtype).tiny).any()):
        raise ValueRangeError("coeffs: expected p(1) != p(0) so that g can be normalised to g(1) = 1, got p(1) == p(0)")
    g = (p - coeffs[..., :1]) / span
    # the end points are exactly 0 and 1 by the normalisation (constant, zero gradient); pin them against round-off
    g = torch.cat([torch.zeros_like(g[..., :1]), g[..., 1:-1], torch.ones_like(g[..., :1])], dim=-1)
    return isotonic_increasing(g) if monotone else g


def _normalise_lut(lut: torch.Tensor) -> torch.Tensor:
    """``(g - g(0)) / (g(1) - g(0))`` per curve, with a typed error for flat curves."""
    span = lut[..., -1:] - lut[..., :1]
    if span.numel() and bool((span <= torch.finfo(span.dtype).tiny).any()):
        raise ValueRangeError("lut: expected g(1) > g(0) on every curve (an increasing response), got a flat/decreasing one")
    return (lut - lut[..., :1]) / span


def fit_polynomial(lut: torch.Tensor, *, order: int = 6) -> torch.Tensor:
    """Least-squares polynomial fit of an inverse response LUT under ``g(0) = 0``, ``g(1) = 1`` (batched).

    ``(B, C, L) -> (B, C, order + 1)``. The LUT is first normalised to ``(g - g(0)) / (g(1) - g(0))``; then, writing
    ``c_K = 1 - sum_{k=1}^{K-1} c_k`` (and ``c_0 = 0``), ``g(z) = z^K + sum_{k=1}^{K-1} c_k (z^k - z^K)`` is linear in
    the free coefficients, solved for every curve at once with :func:`torch.linalg.lstsq` in float64. The result
    satisfies the constraints exactly and :func:`polynomial_lut` of it reproduces the fit.

    Args:
        lut: ``(B, C, L)`` inverse response, finite, ``g(1) > g(0)``.
        order: polynomial degree ``K >= 1``; needs ``L >= K``.

    Returns:
        ``(B, C, order + 1)`` ascending-power coefficients, dtype of ``lut``.

    Raises:
        DTypeError, ShapeError, ValueRangeError: non-float, not 3-D / too few levels, non-finite or flat curve.
        ConfigError: bad ``order``.

    References:
        Mitsunaga & Nayar, CVPR 1999 (polynomial model with ``c_K = 1 - sum c_k``); seed 002 eq. 3.5.

    Example:
        >>> z = torch.linspace(0, 1, 256)
        >>> c = fit_polynomial((0.5 * z + 0.5 * z**2).expand(1, 1, 256), order=2)
        >>> torch.allclose(c, torch.tensor([[[0.0, 0.5, 0.5]]]), atol=1e-5)
        True
    """
    order = check_int(order, "order", minimum=1)
    _check_lut(lut)
    b, c, n_levels = lut.shape
    if n_levels < order:
        raise ShapeError(f"lut: expected at least order = {order} levels for the fit, got {tuple(lut.shape)}")
    y = _normalise_lut(lut.to(torch.float64))
    z = torch.linspace(0.0, 1.0, n_levels, dtype=torch.float64, device=lut.device)
    pw = _powers(z, order + 1)  # (L, K + 1)
    top = pw[:, order]
    free = torch.zeros(b, c, max(order - 1, 0), dtype=torch.float64, device=lut.device)
    if order > 1 and b * c > 0:
        a = pw[:, 1:order] - top.unsqueeze(-1)  # (L, K - 1)
        rhs = (y - top).reshape(b * c, n_levels, 1)
        sol = torch.linalg.lstsq(a.expand(b * c, -1, -1), rhs).solution  # (B*C, K - 1, 1)
        free = sol.reshape(b, c, order - 1)
    last = 1.0 - free.sum(dim=-1, keepdim=True)
    out = torch.cat([torch.zeros(b, c, 1, dtype=torch.float64, device=lut.device), free, last], dim=-1)
    return out.to(lut.dtype)


def _check_basis(basis: EMoRBasis, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    for name in ("E", "f0", "h"):
        t = getattr(basis, name, None)
        if not isinstance(t, torch.Tensor):
            raise ShapeError(f"basis: expected an EMoRBasis with tensors E, f0, h (see torchhdr.io.read_emor), got {basis!r}"[:300])
        check_same_device("coeffs", like, f"basis.{name}", t)
    e, f0, h = basis.E, basis.f0, basis.h
    if e.dim() != 1 or f0.shape != e.shape or h.dim() != 2 or h.shape[-1] != e.shape[0] or e.shape[0] < 2:
        raise ShapeError(
            f"basis: expected E (K,), f0 (K,), h (M, K) with K >= 2, got {tuple(e.shape)}, {tuple(f0.shape)}, "
            f"{tuple(h.shape)}"
        )
    return e.to(like.dtype), f0.to(like.dtype), h.to(like.dtype)


def _check_emor_coeffs(coeffs: torch.Tensor, n_basis: int) -> None:
    check_float(coeffs, "coeffs")
    check_ndim(coeffs, 3, "coeffs", "(B, C, M)")
    if coeffs.shape[-1] > n_basis:
        raise ShapeError(f"coeffs: expected (B, C, M) with M <= {n_basis} basis functions, got {tuple(coeffs.shape)}")
    check_values(coeffs, "coeffs")


def emor_forward(coeffs: torch.Tensor, basis: EMoRBasis) -> torch.Tensor:
    """EMoR forward response ``f = f0 + sum_{m<M} c_m h_m`` on the basis grid ``E`` (no monotone projection).

    ``(B, C, M) -> (B, C, K)``; uses the first ``M`` basis functions. Differentiable in ``coeffs``.

    Args:
        coeffs: ``(B, C, M)`` EMoR coefficients, ``0 <= M <= basis.h.shape[0]``.
        basis: :class:`torchhdr.io.emor.EMoRBasis` (tensors on the device of ``coeffs``; cast to its dtype).

    Returns:
        ``(B, C, K)`` forward response values at ``basis.E``.

    Raises:
        DTypeError, ShapeError, ValueRangeError: bad coeffs / basis. DeviceError: basis on another device.

    References:
        Grossberg & Nayar, "Modeling the Space of Camera Response Functions", TPAMI 2004 (EMoR).

    Example:
        >>> from torchhdr.io.emor import EMoRBasis
        >>> E = torch.linspace(0, 1, 5, dtype=torch.float64)
        >>> basis = EMoRBasis(E, E, torch.ones(1, 5, dtype=torch.float64))
        >>> emor_forward(torch.tensor([[[0.5]]], dtype=torch.float64), basis).tolist()
        [[[0.5, 0.75, 1.0, 1.25, 1.5]]]
    """
    check_float(coeffs, "coeffs")
    _, f0, h = _check_basis(basis, coeffs)
    _check_emor_coeffs(coeffs, h.shape[0])
    return f0 + coeffs @ h[: coeffs.shape[-1]]


def _interp_rows(x: torch.Tensor, xp: torch.Tensor, fp: torch.Tensor) -> torch.Tensor:
    """Row-wise linear interpolation: ``x (R, Q)``, non-decreasing ``xp (R, K)``, ``fp (K,)`` -> ``(R, Q)``.

    Outside ``[xp[0], xp[-1]]`` the end values of ``fp`` are held; flat runs resolve to the right-most sample.
    Differentiable in ``xp`` and ``x``.
    """
    k = xp.shape[-1]
    idx = torch.searchsorted(xp.detach().contiguous(), x.detach().contiguous(), right=True).clamp(1, k - 1)
    x0, x1 = torch.gather(xp, 1, idx - 1), torch.gather(xp, 1, idx)
    f0, f1 = fp[idx - 1], fp[idx]
    span = x1 - x0
    ok = span > torch.finfo(span.dtype).tiny
    t = torch.where(ok, (x - x0) / torch.where(ok, span, torch.ones_like(span)), torch.ones_like(span))
    out = f0 + t.clamp(0.0, 1.0) * (f1 - f0)
    out = torch.where(x <= xp[:, :1], fp[0].expand_as(out), out)
    return torch.where(x >= xp[:, -1:], fp[-1].expand_as(out), out)


def emor_lut(coeffs: torch.Tensor, basis: EMoRBasis, *, levels: int = 256) -> torch.Tensor:
    """EMoR inverse response LUT: invert the forward curve ``f = f0 + sum c_m h_m`` onto the ``z`` grid.

    ``(B, C, M) -> (B, C, L)``. The forward curve on ``E`` is clipped to [0, 1] and made non-decreasing by a running
    maximum (the documented projection; a no-op for monotone curves in [0, 1]), then ``g(z_i)`` is the ``E`` at which the piecewise-linear
    ``f`` reaches ``z_i`` (vectorised ``searchsorted`` + interpolation), clipped to ``E[0]`` / ``E[-1]`` outside
    ``f``'s range. With zero coefficients this is the inverse of ``f0``. Differentiable in ``coeffs`` (a.e.).

    Args:
        coeffs: ``(B, C, M)`` EMoR coefficients (``M <= 25`` for the published basis); M = 0 gives ``f0``.
        basis: :class:`torchhdr.io.emor.EMoRBasis` from :func:`torchhdr.io.read_emor` (the function reads no files).
        levels: number of LUT levels ``L >= 2``.

    Returns:
        ``(B, C, L)`` non-decreasing LUT, ``g(0) = E[0] = 0`` and ``g(1) = 1`` for the published basis.

    Raises:
        DTypeError, ShapeError, ValueRangeError: bad coeffs / basis. DeviceError: basis on another device.
        ConfigError: bad ``levels``.

    References:
        Grossberg & Nayar, "Modeling the Space of Camera Response Functions", TPAMI 2004 (EMoR).

    Example:
        >>> from torchhdr.io.emor import EMoRBasis  # real basis: torchhdr.io.read_emor("emor.txt")
        >>> E = torch.linspace(0, 1, 101, dtype=torch.float64)
        >>> basis = EMoRBasis(E, E.sqrt(), torch.sin(torch.pi * E).unsqueeze(0))  # f0 = sqrt, one basis function
        >>> [round(v, 6) for v in emor_lut(torch.zeros(1, 1, 1, dtype=torch.float64), basis, levels=3)[0, 0].tolist()]
        [0.0, 0.25, 1.0]
    """
    levels = _levels(levels)
    f = emor_forward(coeffs, basis)
    e = basis.E.to(coeffs.dtype)
    b, c, k = f.shape
    f = torch.cummax(f.clamp(0.0, 1.0), dim=-1).values.reshape(b * c, k)
    z = _zgrid(levels, coeffs).expand(b * c, levels)
    return _interp_rows(z, f, e).reshape(b, c, levels)


def fit_emor(lut: torch.Tensor, basis: EMoRBasis, *, M: int = 5) -> torch.Tensor:
    """Least-squares EMoR coefficients for a given inverse response LUT (fit of the forward curve), batched.

    ``(B, C, L) -> (B, C, M)``. The LUT is normalised to ``(g - g(0)) / (g(1) - g(0))`` and made non-decreasing
    (running maximum); the forward curve ``f(E)`` is obtained by inverting it on the basis grid ``E`` (linear
    interpolation); then ``min_c ||f0 + H_M^T c - f||^2`` over the ``K`` grid points (Grossberg & Nayar's
    least-squares projection onto the first ``M`` principal components), solved in float64 with
    :func:`torch.linalg.lstsq`.

    Args:
        lut: ``(B, C, L)`` inverse response, finite, ``g(1) > g(0)``.
        basis: :class:`torchhdr.io.emor.EMoRBasis` (tensors on the device of ``lut``).
        M: number of basis functions, ``1 <= M <= basis.h.shape[0]``.

    Returns:
        ``(B, C, M)`` coefficients in the dtype of ``lut``; :func:`emor_lut` of them gives the fitted LUT.

    Raises:
        DTypeError, ShapeError, ValueRangeError: bad LUT or basis. DeviceError: basis on another device.
        ConfigError: bad ``M``.

    References:
        Grossberg & Nayar, TPAMI 2004 (EMoR; least-squares projection onto the first M principal components).

    Example:
        >>> from torchhdr.io.emor import EMoRBasis
        >>> E = torch.linspace(0, 1, 1001, dtype=torch.float64)
        >>> h = torch.sin(torch.pi * E) / torch.sin(torch.pi * E).norm()
        >>> basis = EMoRBasis(E, E.sqrt(), h.unsqueeze(0))
        >>> c = torch.tensor([[[2.0]]], dtype=torch.float64)
        >>> round(fit_emor(emor_lut(c, basis, levels=1024), basis, M=1).item(), 2)
        2.0
    """
    _check_lut(lut)
    e, f0, h = _check_basis(basis, lut.to(torch.float64))
    M = check_int(M, "M", minimum=1, maximum=h.shape[0])
    b, c, n_levels = lut.shape
    g = _normalise_lut(lut.to(torch.float64))
    g = torch.cummax(g, dim=-1).values.reshape(b * c, n_levels)
    z = torch.linspace(0.0, 1.0, n_levels, dtype=torch.float64, device=lut.device)
    f = _interp_rows(e.expand(b * c, -1), g, z)  # (B*C, K) forward response at E
    if b * c == 0:
        return lut.new_zeros(b, c, M)
    a = h[:M].T  # (K, M)
    rhs = (f - f0).unsqueeze(-1)  # (B*C, K, 1)
    sol = torch.linalg.lstsq(a.expand(b * c, -1, -1), rhs).solution
    return sol.reshape(b, c, M).to(lut.dtype)
