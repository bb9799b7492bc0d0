"""Known camera responses for synthetic ground truth.

A *forward* camera response ``f`` maps sensor exposure (linear, normalised so that saturation is 1) to a pixel
value: ``f: [0, 1] -> [0, 1]``, monotone non-decreasing, ``f(0) = 0`` and ``f(1) = 1``. Its inverse ``g = f^{-1}``
is what torchhdr's calibration ops estimate and what the merge ops consume, as a look-up table sampled at ``L``
evenly spaced pixel levels ``z_i = i / (L - 1)`` (see :mod:`torchhdr.calibration.response`).

Every response object here offers

* ``forward(x)``: ``f`` applied elementwise to a tensor of any shape (differentiable, vectorised; sampled curves use
  linear interpolation). Inputs are clamped to [0, 1].
* ``inverse(z)``: ``g = f^{-1}`` elementwise (closed form where one exists, otherwise interpolation / bisection).
* ``inverse_lut(levels=256, dtype=..., device=...)``: the true ``g`` as an ``(L,)`` tensor normalised to ``g(1) = 1``.

Factories: :func:`response_gamma`, :func:`response_sigmoid`, :func:`response_polynomial`,
:func:`response_from_samples` (e.g. a DoRF curve), :func:`response_dorf` (load one curve from the DoRF ``.npz``),
and :class:`ChannelResponses` which applies one response per colour channel (dim ``-3``).

References:
    M. D. Grossberg and S. K. Nayar, "What is the Space of Camera Response Functions?", CVPR 2003 (DoRF, 201
    curves). P. E. Debevec and J. Malik, SIGGRAPH 1997 (seed 002): ``g = f^{-1}`` convention.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from ..core.checks import check_positive
from ..core.errors import ConfigError, ShapeError

__all__ = [
    "CameraResponse",
    "GammaResponse",
    "SigmoidResponse",
    "PolynomialResponse",
    "SampledResponse",
    "ChannelResponses",
    "response_gamma",
    "response_sigmoid",
    "response_polynomial",
    "response_from_samples",
    "response_dorf",
    "as_channel_responses",
]


def _interp(x: torch.Tensor, xp: torch.Tensor, fp: torch.Tensor) -> torch.Tensor:
    """Vectorised 1-D linear interpolation ``np.interp(x, xp, fp)`` for increasing ``xp`` (differentiable in x).

    Values outside ``[xp[0], xp[-1]]`` are held at the end values. Flat runs in ``xp`` (equal neighbours) are
    resolved to the right-most sample.
    """
    xp = xp.to(device=x.device, dtype=x.dtype)
    fp = fp.to(device=x.device, dtype=x.dtype)
    k = xp.numel()
    flat = x.reshape(-1)
    idx = torch.searchsorted(xp, flat.detach().contiguous(), right=True).clamp(1, k - 1)
    x0, x1 = xp[idx - 1], xp[idx]
    f0, f1 = fp[idx - 1], fp[idx]
    span = x1 - x0
    ok = span > 0
    t = torch.where(ok, (flat - x0) / torch.where(ok, span, torch.ones_like(span)), torch.ones_like(span))
    out = f0 + t.clamp(0.0, 1.0) * (f1 - f0)
    out = torch.where(flat <= xp[0], fp[0].expand_as(out), out)
    out = torch.where(flat >= xp[-1], fp[-1].expand_as(out), out)
    return out.reshape(x.shape)


class CameraResponse:
    """Base class of forward camera responses ``f: [0, 1] -> [0, 1]`` (monotone, ``f(0) = 0``, ``f(1) = 1``).

    Subclasses implement :meth:`_forward` (on values already clamped to [0, 1]) and may override :meth:`_inverse`;
    the default inverse is a vectorised bisection (60 halvings, float64), exact to double precision.
    """

    name = "response"

    def _forward(self, x: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def _inverse(self, z: torch.Tensor) -> torch.Tensor:
        z64 = z.detach().to(torch.float64)
        lo = torch.zeros_like(z64)
        hi = torch.ones_like(z64)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            below = self._forward(mid) < z64
            lo = torch.where(below, mid, lo)
            hi = torch.where(below, hi, mid)
        return (0.5 * (lo + hi)).to(z.dtype)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``f(x)`` elementwise; ``x`` (any shape, float) is clamped to [0, 1]. Same shape, dtype and device."""
        if not isinstance(x, torch.Tensor) or not x.is_floating_point():
            raise TypeError(f"forward: expected a floating-point tensor, got {type(x).__name__}")
        return self._forward(x.clamp(0.0, 1.0))

    __call__ = forward

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        """``g(z) = f^{-1}(z)`` elementwise; ``z`` is clamped to [0, 1]. Same shape, dtype and device."""
        if not isinstance(z, torch.Tensor) or not z.is_floating_point():
            raise TypeError(f"inverse: expected a floating-point tensor, got {type(z).__name__}")
        return self._inverse(z.clamp(0.0, 1.0))

    def inverse_lut(
        self, levels: int = 256, *, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """The true inverse response ``g`` sampled at ``z_i = i / (levels - 1)``: an ``(L,)`` tensor, ``g(1) = 1``.

        Computed in float64 and cast to ``dtype``.
        """
        if isinstance(levels, bool) or not isinstance(levels, int) or levels < 2:
            raise ConfigError(f"levels: expected an int >= 2, got {levels!r}")
        z = torch.linspace(0.0, 1.0, levels, dtype=torch.float64, device=device)
        g = self.inverse(z)
        return (g / g[-1]).to(dtype)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class GammaResponse(CameraResponse):
    """``f(x) = x^(1/gamma)``, ``g(z) = z^gamma``."""

    name = "gamma"

    def __init__(self, gamma: float = 2.2) -> None:
        self.gamma = check_positive(gamma, "gamma")

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        # x ** p has an infinite derivative at 0 for p < 1; clamp the base for the gradient only.
        return torch.where(x > 0, x.clamp_min(torch.finfo(x.dtype).tiny) ** (1.0 / self.gamma), torch.zeros_like(x))

    def _inverse(self, z: torch.Tensor) -> torch.Tensor:
        return z**self.gamma

    def __repr__(self) -> str:
        return f"GammaResponse(gamma={self.gamma})"


class SigmoidResponse(CameraResponse):
    """Normalised Naka-Rushton sigmoid ``f(x) = (1 + m^n) x^n / (x^n + m^n)`` (S-shaped in log exposure).

    ``n = contrast`` (> 0; ``n > 1`` is also S-shaped in linear exposure, ``n <= 1`` concave like most cameras),
    ``m = midpoint`` (> 0, the exposure of the half-way point before normalisation). Closed-form inverse
    ``g(z) = m (z / (1 + m^n - z))^(1/n)``.
    """

    name = "sigmoid"

    def __init__(self, contrast: float = 1.5, midpoint: float = 0.15) -> None:
        self.contrast = check_positive(contrast, "contrast")
        self.midpoint = check_positive(midpoint, "midpoint")

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        n, m = self.contrast, self.midpoint
        xn = torch.where(x > 0, x.clamp_min(torch.finfo(x.dtype).tiny) ** n, torch.zeros_like(x))
        return (1.0 + m**n) * xn / (xn + m**n)

    def _inverse(self, z: torch.Tensor) -> torch.Tensor:
        n, m = self.contrast, self.midpoint
        ratio = z / (1.0 + m**n - z)
        return m * torch.where(ratio > 0, ratio.clamp_min(torch.finfo(z.dtype).tiny) ** (1.0 / n), torch.zeros_like(z))

    def __repr__(self) -> str:
        return f"SigmoidResponse(contrast={self.contrast}, midpoint={self.midpoint})"


class PolynomialResponse(CameraResponse):
    """``f(x) = (p(x) - p(0)) / (p(1) - p(0))`` with ``p(x) = sum_k coeffs[k] x^k`` (ascending powers).

    The polynomial must be non-decreasing on [0, 1] (checked on a dense grid). Inverse by bisection.
    """

    name = "polynomial"

    def __init__(self, coeffs: Sequence[float]) -> None:
        try:
            c = [float(v) for v in coeffs]
        except TypeError:
            raise ConfigError(f"coeffs: expected a sequence of numbers (ascending powers), got {coeffs!r}") from None
        if len(c) < 2 or not all(math.isfinite(v) for v in c):
            raise ConfigError(f"coeffs: expected at least 2 finite coefficients (ascending powers), got {coeffs!r}")
        self.coeffs = c
        grid = torch.linspace(0.0, 1.0, 4097, dtype=torch.float64)
        p = self._poly(grid)
        span = float(p[-1] - p[0])
        if not span > 0:
            raise ConfigError(f"coeffs: expected p(1) > p(0) so the response can be normalised, got {coeffs!r}")
        if bool((p.diff() < -1e-12 * span).any()):
            raise ConfigError(f"coeffs: expected a polynomial non-decreasing on [0, 1], got {coeffs!r}")
        self._p0, self._span = float(p[0]), span

    def _poly(self, x: torch.Tensor) -> torch.Tensor:
        out = torch.full_like(x, self.coeffs[-1])
        for c in reversed(self.coeffs[:-1]):
            out = out * x + c
        return out

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        return (self._poly(x) - self._p0) / self._span

    def __repr__(self) -> str:
        return f"PolynomialResponse(coeffs={self.coeffs})"


class SampledResponse(CameraResponse):
    """A response given by samples ``values[k] = f(irradiance[k])``, linearly interpolated (both ways).

    Irradiance is normalised to ``[0, 1]`` by its last sample (and must start at 0 and increase strictly), values
    are normalised to ``(v - v[0]) / (v[-1] - v[0])`` and must be non-decreasing.
    """

    name = "sampled"

    def __init__(self, irradiance: torch.Tensor, values: torch.Tensor, *, name: str = "sampled") -> None:
        x = torch.as_tensor(irradiance, dtype=torch.float64).detach().cpu()
        v = torch.as_tensor(values, dtype=torch.float64).detach().cpu()
        if x.dim() != 1 or v.dim() != 1 or x.numel() != v.numel() or x.numel() < 2:
            raise ShapeError(
                f"irradiance, values: expected two 1-D tensors (K,) of equal length K >= 2, got "
                f"{tuple(x.shape)} and {tuple(v.shape)}"
            )
        if not bool(torch.isfinite(x).all() and torch.isfinite(v).all()):
            raise ConfigError("irradiance, values: expected finite samples, got NaN/Inf")
        if not bool((x.diff() > 0).all()):
            raise ConfigError("irradiance: expected strictly increasing samples")
        if float(x[0]) < 0 or float(x[-1]) <= 0:
            raise ConfigError(f"irradiance: expected samples in [0, max] with max > 0, got [{float(x[0])}, {float(x[-1])}]")
        if not bool((v.diff() >= 0).all()) or not float(v[-1]) > float(v[0]):
            raise ConfigError("values: expected a non-decreasing response with values[-1] > values[0]")
        x = x / x[-1]
        v = (v - v[0]) / (v[-1] - v[0])
        if float(x[0]) > 0:  # extend to f(0) = 0
            x = torch.cat([x.new_zeros(1), x])
            v = torch.cat([v.new_zeros(1), v])
        self.irradiance, self.values, self.name = x, v, name

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        return _interp(x, self.irradiance, self.values)

    def _inverse(self, z: torch.Tensor) -> torch.Tensor:
        # inverse of a piecewise-linear monotone curve: interpolate the swapped samples (flat runs -> right end)
        return _interp(z, self.values, self.irradiance)

    def __repr__(self) -> str:
        return f"SampledResponse(name={self.name!r}, samples={self.irradiance.numel()})"


class ChannelResponses:
    """One forward response per colour channel, applied along dim ``-3`` (``(..., C, H, W)``).

    Example:
        >>> r = ChannelResponses([response_gamma(2.0), response_gamma(2.2), response_gamma(2.4)])
        >>> r.forward(torch.full((1, 3, 2, 2), 0.25)).shape
        torch.Size([1, 3, 2, 2])
        >>> r.inverse_lut(16).shape
        torch.Size([3, 16])
    """

    def __init__(self, responses: Sequence[CameraResponse]) -> None:
        responses = list(responses)
        if not responses or not all(isinstance(r, CameraResponse) for r in responses):
            raise ConfigError(f"responses: expected a non-empty list of CameraResponse objects, got {responses!r}")
        self.responses = responses

    @property
    def channels(self) -> int:
        return len(self.responses)

    def _check(self, x: torch.Tensor, name: str) -> None:
        if not isinstance(x, torch.Tensor) or x.dim() < 3 or x.shape[-3] not in (1, self.channels):
            raise ShapeError(
                f"{name}: expected a tensor (..., C, H, W) with C = {self.channels}, got "
                f"{tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__}"
            )

    def _map(self, x: torch.Tensor, inverse: bool) -> torch.Tensor:
        x = x.expand(*x.shape[:-3], self.channels, *x.shape[-2:]) if x.shape[-3] == 1 else x
        outs = [(r.inverse if inverse else r.forward)(x[..., c, :, :]) for c, r in enumerate(self.responses)]
        return torch.stack(outs, dim=-3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Per-channel ``f``: ``(..., C, H, W) -> (..., C, H, W)``."""
        self._check(x, "x")
        return self._map(x, inverse=False)

    __call__ = forward

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        """Per-channel ``g = f^{-1}``: ``(..., C, H, W) -> (..., C, H, W)``."""
        self._check(z, "z")
        return self._map(z, inverse=True)

    def inverse_lut(
        self, levels: int = 256, *, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """True per-channel inverse LUTs ``(C, L)``, each normalised to ``g(1) = 1``."""
        return torch.stack([r.inverse_lut(levels, dtype=dtype, device=device) for r in self.responses])

    def __repr__(self) -> str:
        return f"ChannelResponses({self.responses!r})"


def response_gamma(gamma: float = 2.2) -> GammaResponse:
    """Gamma response ``f(x) = x^(1/gamma)`` (inverse LUT ``g(z) = z^gamma``).

    Args:
        gamma: > 0 (2.2 by default, roughly sRGB).

    Returns:
        a :class:`GammaResponse`.

    Raises:
        ConfigError: gamma not a finite positive number.

    Example:
        >>> r = response_gamma(2.0)
        >>> r.forward(torch.tensor([0.0, 0.25, 1.0]))
        tensor([0.0000, 0.5000, 1.0000])
        >>> r.inverse_lut(3)
        tensor([0.0000, 0.2500, 1.0000])
    """
    return GammaResponse(gamma)


def response_sigmoid(contrast: float = 1.5, midpoint: float = 0.15) -> SigmoidResponse:
    """Normalised sigmoid (Naka-Rushton) response ``f(x) = (1 + m^n) x^n / (x^n + m^n)``.

    Args:
        contrast: exponent ``n > 0``; > 1 gives an S-curve with a toe in the shadows.
        midpoint: ``m > 0``, exposure at the curve's half-way point before normalisation.

    Returns:
        a :class:`SigmoidResponse`.

    Raises:
        ConfigError: a parameter not a finite positive number.

    Example:
        >>> r = response_sigmoid()
        >>> z = r.forward(torch.tensor([0.0, 0.1, 1.0]))
        >>> torch.allclose(r.inverse(z), torch.tensor([0.0, 0.1, 1.0]), atol=1e-6)
        True
    """
    return SigmoidResponse(contrast, midpoint)


def response_polynomial(coeffs: Sequence[float]) -> PolynomialResponse:
    """Polynomial response (Mitsunaga & Nayar style) ``f(x) = (p(x) - p(0)) / (p(1) - p(0))``.

    Args:
        coeffs: ascending-power coefficients ``c_0, c_1, ...`` of ``p``; ``p`` must be non-decreasing on [0, 1].

    Returns:
        a :class:`PolynomialResponse` (inverse by bisection).

    Raises:
        ConfigError: fewer than 2 coefficients, non-finite, or not monotone on [0, 1].

    Example:
        >>> r = response_polynomial([0.0, 1.8, -0.8])
        >>> r.forward(torch.tensor([0.5]))
        tensor([0.7000])
    """
    return PolynomialResponse(coeffs)


def response_from_samples(irradiance: torch.Tensor, values: torch.Tensor, *, name: str = "sampled") -> SampledResponse:
    """Response from samples ``values = f(irradiance)`` (e.g. one DoRF curve), linear interpolation both ways.

    Args:
        irradiance: ``(K,)`` strictly increasing, >= 0 (normalised by its last sample).
        values: ``(K,)`` non-decreasing pixel values (normalised to [0, 1]).
        name: label shown in ``repr``.

    Returns:
        a :class:`SampledResponse`.

    Raises:
        ShapeError: not two 1-D sequences of equal length >= 2.
        ConfigError: non-finite, non-increasing irradiance or decreasing values.

    Example:
        >>> x = torch.linspace(0, 1, 11)
        >>> r = response_from_samples(x, x.sqrt())
        >>> r.forward(torch.tensor([0.25]))  # interpolated between samples 0.2 and 0.3
        tensor([0.4975])
    """
    return SampledResponse(irradiance, values, name=name)


def response_dorf(path: str, index: int) -> SampledResponse:
    """Load curve ``index`` (0..200) of the DoRF database from ``dorf_201_curves.npz``.

    The file holds ``I`` (irradiance grid, 201 x 1024, the same row for every curve), ``B`` (brightness = pixel value
    per curve, 201 x 1024) and the inverse curves ``invB`` (pixel grid) / ``invI`` (irradiance).

    Args:
        path: path of the ``.npz`` file.
        index: curve index in ``[0, 200]``.

    Returns:
        a :class:`SampledResponse` with ``f`` = (``I[index]`` -> ``B[index]``).

    Raises:
        ConfigError: index out of range.
        OSError: the file cannot be read.
    """
    import numpy as np

    with np.load(path) as data:
        irr, bright = data["I"], data["B"]
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < bright.shape[0]:
            raise ConfigError(f"index: expected an int in [0, {bright.shape[0] - 1}], got {index!r}")
        return SampledResponse(torch.from_numpy(irr[index].astype(np.float64)),
                               torch.from_numpy(bright[index].astype(np.float64)), name=f"dorf[{index}]")


_NAMED = {"gamma": response_gamma, "sigmoid": response_sigmoid, "linear": lambda: response_gamma(1.0)}


def as_channel_responses(response: object, channels: int) -> ChannelResponses:
    """Resolve a response spec to :class:`ChannelResponses` with ``channels`` entries.

    Accepts ``"gamma"``, ``"sigmoid"``, ``"linear"``, a :class:`CameraResponse` (used for every channel), a list of
    ``channels`` responses / names, or a :class:`ChannelResponses`.

    Raises:
        ConfigError: unknown name, wrong type or wrong number of per-channel responses.
    """

    def one(r: object) -> CameraResponse:
        if isinstance(r, CameraResponse):
            return r
        if isinstance(r, str) and r in _NAMED:
            return _NAMED[r]()
        raise ConfigError(
            f"response: expected one of {', '.join(map(repr, _NAMED))}, a CameraResponse from "
            f"torchhdr.testing.responses, or a list of {channels} of them, got {r!r}"
        )

    if isinstance(response, ChannelResponses):
        rs = response.responses
    elif isinstance(response, (list, tuple)):
        rs = [one(r) for r in response]
    else:
        rs = [one(response)] * channels
    if len(rs) != channels:
        raise ConfigError(f"response: expected {channels} per-channel responses (one per channel), got {len(rs)}")
    return ChannelResponses(rs)
