"""Merge weighting functions: every classic scheme of seed 002 section 3.3.2, seed 003 section 2 and seed 004.

A merge estimates radiance as the weighted average ``E = sum_n w_n E_n / sum_n w_n`` of the per-frame estimates
``E_n = g(Z_n) / t_n`` (seed 002 eq. 3.14). The weighting functions differ in what they depend on:

===================  ===========================================================  ======================
name                 definition                                                   depends on
===================  ===========================================================  ======================
``hat``              ``min(Z - Zmin, Zmax - Z)`` (eq. 3.15)                       Z
``opencv``           OpenCV's 8-bit triangle, epsilon at 0 and 255                Z
``gaussian``         ``exp(-(Z - 0.5)^2 / (2 sigma^2))``, sigma 0.2               Z
``broad_hat``        ``1 - (2 Z - 1)^12`` (Ward's Photosphere / Akyuz)            Z
``mann_picard``      ``f'(X) = 1 / g'(Z)`` (eq. 3.16)                             Z, response
``mitsunaga_nayar``  ``g(Z) / g'(Z)`` (SNR, eq. 3.17)                             Z, response
``robertson``        ``w_gauss(Z) t^2`` (eq. 3.19)                                Z, t
``tsin``             ``1 / sigma(Z)`` (eq. 3.24)                                  Z, response, t, noise
``kirk_andersen``    ``1 / sigma^2(X / t) = t^2 / sigma^2(X)`` (eq. 3.25)         Z, response, t, noise
``granados``         ``(a t)^2 / (K (a t E + k D t) + k sigma_R^2)`` (004 eq. 1)  E (iterated), t, noise
``madden``           1 for the longest unclipped exposure, else 0                 Z, t (all frames)
``tocci``            blended winner-take-all (longest first, ramp near clip)      Z, t (all frames)
===================  ===========================================================  ======================

Every function is 0 on clipped values (``Z = 0`` or ``Z = 1``; OpenCV's table keeps its 1e-6 epsilon there): a
merge counts a frame as *informative* for a pixel only when its weight is above the function's *clip floor*
(:func:`weight_floor`). The overall scale of a weighting does not matter to a normalised merge.

Noise parameters (``noise=`` of the merges, a dict) describe the sensor in the signal units of the inverse response
``g`` (the values ``g(Z)``, before division by ``t``), Poisson-Gaussian as in seed 004 (photon transfer):

* ``gain`` (K): signal units per photo-electron; shot-noise variance ``K s`` for a signal ``s``;
* ``read``: read-noise standard deviation (signal units);
* ``dark``: dark-current signal per second (signal units / s; default 0);
* ``dark_frame``: True when a dark frame was subtracted (seed 004 eq. 1: read and dark variance count twice);
* ``pixel_gain``: optional per-pixel gain / flat field ``a`` (tensor ``(B or 1, 1 or C, H, W)``; function form
  only), the merge then returns the flat-field-corrected ``E = g(Z) / (a t)``.

The variance of a frame's signal is ``sigma^2(s) = K (s + k D t) + k sigma_R^2`` with ``k = 2`` after dark-frame
subtraction, else 1 (:func:`noise_variance`). :func:`torchhdr.testing.synthetic_stack` with ``noise=(shot, read)``
and its normalised response (``g(1) = 1``) corresponds to ``gain = shot^2, read = read``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch

from ..core.checks import check_choice, check_float, check_positive, check_tensor
from ..core.errors import ConfigError, ShapeError
from ..core.registry import HDROp, register_op

__all__ = [
    "EXPOSURE_SCALED_WEIGHTS",
    "MERGE_WEIGHTS",
    "NOISE_WEIGHTS",
    "FrameWeights",
    "check_noise",
    "frame_weights",
    "merge_weights",
    "noise_variance",
    "response_at",
    "unclipped",
    "weight_floor",
    "weights_broad_hat",
    "weights_gaussian",
    "weights_granados",
    "weights_hat",
    "weights_kirk_andersen",
    "weights_madden",
    "weights_mann_picard",
    "weights_mitsunaga_nayar",
    "weights_opencv",
    "weights_robertson",
    "weights_tocci",
    "weights_tsin",
]

#: names accepted by :func:`merge_weights` and the ``weights=`` argument of the merges
MERGE_WEIGHTS = (
    "hat",
    "opencv",
    "gaussian",
    "broad_hat",
    "mann_picard",
    "mitsunaga_nayar",
    "robertson",
    "tsin",
    "kirk_andersen",
    "granados",
    "madden",
    "tocci",
)
#: weightings whose definition already contains the ``t^2`` of an ML weight of ``E_n = g(Z_n) / t_n``
EXPOSURE_SCALED_WEIGHTS = ("robertson", "kirk_andersen", "granados")
#: weightings that use the ``noise`` parameters (``granados`` requires them; the others fall back to quantisation)
NOISE_WEIGHTS = ("tsin", "kirk_andersen", "granados")
#: weightings that need every frame of the pixel at once (winner-take-all)
_CROSS_FRAME = ("madden", "tocci")
#: weightings evaluated on the response (g and / or its slope)
_RESPONSE_WEIGHTS = ("mann_picard", "mitsunaga_nayar", "tsin", "kirk_andersen")

#: OpenCV's epsilon at levels 0 and 255 (``triangleWeights`` in ``modules/photo/src/hdr_common.cpp``, OpenCV >= 4.9)
_OPENCV_EPS = 1e-6
_NOISE_KEYS = ("gain", "read", "dark", "dark_frame", "pixel_gain")


def unclipped(values: torch.Tensor) -> torch.Tensor:
    """``0 < Z < 1``: values that are neither black-clipped nor saturated (bool, same shape).

    Example:
        >>> unclipped(torch.tensor([0.0, 0.5, 1.0])).tolist()
        [False, True, False]
    """
    return (values > 0.0) & (values < 1.0)


def _slope_floor(slope: torch.Tensor) -> torch.Tensor:
    """``g'`` clamped away from 0 (flat LUT segments) so that ``1 / g'`` stays finite in the dtype."""
    return slope.clamp_min(math.sqrt(torch.finfo(slope.dtype).tiny))


def weights_hat(values: torch.Tensor, *, low: float = 0.0, high: float = 1.0) -> torch.Tensor:
    """Debevec & Malik's hat (triangle) weight (seed 002 eq. 3.15).

    ``w(z) = z - low`` for ``z <= (low + high) / 2``, ``high - z`` above, and 0 outside ``[low, high]``.

    Args:
        values: pixel values in [0, 1], any shape.
        low, high: the ends of the hat (``0, 1`` by default; colour-hdri uses ``0.01, 0.99``).

    Returns:
        weights, same shape and dtype, >= 0.

    References:
        P. E. Debevec and J. Malik, "Recovering High Dynamic Range Radiance Maps from Photographs", SIGGRAPH 1997.

    Example:
        >>> weights_hat(torch.tensor([0.0, 0.25, 0.5, 1.0]))
        tensor([0.0000, 0.2500, 0.5000, 0.0000])
    """
    mid = 0.5 * (low + high)
    w = torch.where(values <= mid, values - low, high - values)
    return w.clamp_min(0.0)


def weights_opencv(values: torch.Tensor) -> torch.Tensor:
    """OpenCV's ``MergeDebevec`` triangle weights as a function of values in [0, 1].

    Values are quantised to 8-bit levels ``k = round(255 z)``; ``w = k`` for ``1 <= k <= 127``, ``255 - k`` for
    ``128 <= k <= 254`` and ``1e-6`` at ``k = 0`` and ``k = 255``, all divided by 255 (the scale does not change a
    merge). This is ``triangleWeights()`` of OpenCV 4.9+ / 5.x (verified against the installed OpenCV 5.1 by
    inverting ``cv2.MergeDebevec`` on two-frame stacks); OpenCV 3.x-4.8 used ``k + 1`` / ``256 - k`` instead, which
    gives no level a near-zero weight. Piecewise constant: the gradient with respect to ``values`` is 0.

    Args:
        values: pixel values in [0, 1], any shape (clamped to [0, 1] before quantisation).

    Returns:
        weights, same shape and dtype, in ``[1e-6 / 255, 127 / 255]``.

    Raises:
        DTypeError: ``values`` is not a floating-point tensor.

    References:
        OpenCV ``modules/photo/src/hdr_common.cpp`` (``triangleWeights``) and ``merge.cpp`` (``MergeDebevec``).

    Example:
        >>> w = weights_opencv(torch.tensor([0.0, 1 / 255, 127 / 255, 128 / 255, 254 / 255, 1.0])) * 255
        >>> w.round(decimals=3).tolist(), bool(w[0] > 0)
        ([0.0, 1.0, 127.0, 127.0, 1.0, 0.0], True)
    """
    check_float(values, "values")
    k = values.detach().clamp(0.0, 1.0).mul(255.0).round_()
    return torch.minimum(k, 255.0 - k).clamp_min_(_OPENCV_EPS).div_(255.0)


def weights_gaussian(values: torch.Tensor, *, mean: float = 0.5, sigma: float = 0.2) -> torch.Tensor:
    """Gaussian weight around mid-grey: ``w(z) = exp(-(z - mean)^2 / (2 sigma^2))`` on ``0 < z < 1``, 0 at clipped
    values.

    Args:
        values: pixel values in [0, 1], any shape.
        mean, sigma: centre and width (0.5 and 0.2, Mertens' well-exposedness curve).

    Returns:
        weights, same shape and dtype, in [0, 1] (1 at ``z = mean``).

    References:
        T. Mertens, J. Kautz, F. Van Reeth, "Exposure Fusion", Pacific Graphics 2007 (the same curve); seed 002
        section 3.3.2.

    Example:
        >>> weights_gaussian(torch.tensor([0.0, 0.5, 0.7])).round(decimals=4)
        tensor([0.0000, 1.0000, 0.6065])
    """
    w = torch.exp(-0.5 * ((values - mean) / sigma) ** 2)
    return torch.where(unclipped(values), w, torch.zeros_like(w))


def weights_broad_hat(values: torch.Tensor) -> torch.Tensor:
    """Broad hat of Ward's Photosphere and Akyuz & Reinhard: ``w(z) = 1 - (2 z - 1)^12`` (0 at 0 and 1).

    Nearly flat over most of the range: every unclipped value counts about equally.

    Args:
        values: pixel values in [0, 1], any shape.

    Returns:
        weights, same shape and dtype, in [0, 1].

    References:
        G. Ward, Photosphere; A. O. Akyuz and E. Reinhard, "Noise reduction in high dynamic range imaging",
        JVCIR 2007 (seed 004 section 2).

    Example:
        >>> weights_broad_hat(torch.tensor([0.0, 0.5, 1.0]))
        tensor([0., 1., 0.])
    """
    return (1.0 - (2.0 * values - 1.0) ** 12).clamp_min(0.0)


def weights_mann_picard(values: torch.Tensor, slope: torch.Tensor) -> torch.Tensor:
    """Mann & Picard's certainty: the derivative of the camera response, ``w = f'(X) = 1 / g'(Z)`` (eq. 3.16).

    Where the response is steep (``g'`` small) an interval of exposures maps to many levels: little quantisation
    error. 0 at clipped values.

    Args:
        values: pixel values ``Z`` in [0, 1].
        slope: ``g'(Z)``, the derivative of the inverse response at ``Z`` (same shape; see :func:`response_at`).

    Returns:
        weights, same shape and dtype, >= 0.

    References:
        S. Mann and R. W. Picard, "On being 'undigital' with digital cameras", IS&T 1995; seed 002 eq. 3.16.

    Example:
        >>> z = torch.tensor([0.25, 0.5])
        >>> weights_mann_picard(z, 2 * z)  # g(z) = z^2: f'(X) = 1 / (2 z)
        tensor([2., 1.])
    """
    w = 1.0 / _slope_floor(slope)
    return torch.where(unclipped(values), w, torch.zeros_like(w))


def weights_mitsunaga_nayar(values: torch.Tensor, linear: torch.Tensor, slope: torch.Tensor) -> torch.Tensor:
    """Mitsunaga & Nayar's signal-to-noise weight ``w = g(Z) / g'(Z)`` (eq. 3.17, noise independent of the level).

    ``SNR = X / sigma_X * f'(X)``; for a linear camera it is ``t`` (Granados et al.). 0 at clipped values.

    Args:
        values: pixel values ``Z`` in [0, 1].
        linear: ``g(Z)``; slope: ``g'(Z)`` (see :func:`response_at`).

    Returns:
        weights, same shape and dtype, >= 0.

    References:
        T. Mitsunaga and S. K. Nayar, "Radiometric self calibration", CVPR 1999; seed 002 eq. 3.17.

    Example:
        >>> z = torch.tensor([0.25, 0.5])
        >>> weights_mitsunaga_nayar(z, z * z, 2 * z)  # g = z^2: g / g' = z / 2
        tensor([0.1250, 0.2500])
    """
    w = linear.clamp_min(0.0) / _slope_floor(slope)
    return torch.where(unclipped(values), w, torch.zeros_like(w))


def _robertson_curve(values: torch.Tensor) -> torch.Tensor:
    e4 = math.exp(-4.0)
    w = (torch.exp(-((4.0 * values - 2.0) ** 2)) - e4) / (1.0 - e4)
    return torch.where(unclipped(values), w.clamp_min(0.0), torch.zeros_like(w))


def weights_robertson(values: torch.Tensor, exposure: torch.Tensor | None = None) -> torch.Tensor:
    """Robertson et al.'s weight: a Gaussian-like certainty of ``Z`` times ``t^2`` (eq. 3.19, ``w_R = w t^2``).

    ``w(z) = (exp(-(4 z - 2)^2) - e^-4) / (1 - e^-4)``: 1 at mid-grey and exactly 0 at 0 and 1 (the curve of
    Robertson et al. 2003 as tabulated by OpenCV's ``MergeRobertson``). With ``exposure``, the result is
    ``w(z) t^2``, the weight of ``E_n = g(Z_n) / t_n`` in eq. 3.14 that makes it Robertson's ML estimate
    ``sum w t g / sum w t^2``.

    Args:
        values: pixel values ``Z`` in [0, 1].
        exposure: optional exposure times broadcastable to ``values`` (e.g. ``(B, N, 1, 1, 1)``).

    Returns:
        weights, same shape and dtype, >= 0.

    References:
        M. A. Robertson, S. Borman, R. L. Stevenson, "Estimation-theoretic approach to dynamic range enhancement
        using multiple exposures", JEI 2003; seed 002 eq. 3.18-3.19; OpenCV ``RobertsonWeights``.

    Example:
        >>> weights_robertson(torch.tensor([0.0, 0.5, 1.0]))
        tensor([0., 1., 0.])
        >>> weights_robertson(torch.tensor([0.5, 0.5]), torch.tensor([1.0, 2.0]))
        tensor([1., 4.])
    """
    w = _robertson_curve(values)
    if exposure is not None:
        w = w * exposure * exposure
    return w


def check_noise(noise: Mapping[str, Any] | None, name: str = "noise") -> dict[str, Any] | None:
    """Validate sensor noise parameters (see the module docstring); returns a complete dict or None.

    Raises:
        ConfigError: not a mapping, unknown keys, a missing ``gain`` / ``read``, negative or non-finite values, or
            ``gain = read = 0``.

    Example:
        >>> check_noise({"gain": 0.01, "read": 0.002})
        {'gain': 0.01, 'read': 0.002, 'dark': 0.0, 'dark_frame': False, 'pixel_gain': None}
    """
    if noise is None:
        return None
    if not isinstance(noise, Mapping):
        raise ConfigError(f"{name}: expected a mapping {{gain, read[, dark, dark_frame, pixel_gain]}} or None, "
                          f"got {type(noise).__name__}")
    unknown = sorted(set(noise) - set(_NOISE_KEYS))
    if unknown:
        raise ConfigError(f"{name}: unknown key(s) {', '.join(unknown)}; valid keys: {', '.join(_NOISE_KEYS)}")
    missing = [k for k in ("gain", "read") if k not in noise]
    if missing:
        raise ConfigError(f"{name}: expected keys gain and read, missing {', '.join(missing)}")
    out = {
        "gain": check_positive(noise["gain"], f"{name}.gain", allow_zero=True),
        "read": check_positive(noise["read"], f"{name}.read", allow_zero=True),
        "dark": check_positive(noise.get("dark", 0.0), f"{name}.dark", allow_zero=True),
        "dark_frame": noise.get("dark_frame", False),
        "pixel_gain": noise.get("pixel_gain"),
    }
    if not isinstance(out["dark_frame"], bool):
        raise ConfigError(f"{name}.dark_frame: expected a bool, got {out['dark_frame']!r}")
    if out["gain"] == 0.0 and out["read"] == 0.0:
        raise ConfigError(f"{name}: expected gain > 0 or read > 0 (a noiseless sensor has no noise weights)")
    a = out["pixel_gain"]
    if a is not None:
        check_tensor(a, f"{name}.pixel_gain")
        check_float(a, f"{name}.pixel_gain")
        if a.dim() != 4:
            raise ShapeError(f"{name}.pixel_gain: expected a (B, C, H, W) tensor (B and C may be 1), got shape "
                             f"{tuple(a.shape)}")
        if not bool(torch.isfinite(a).all()) or bool((a <= 0).any()):
            raise ConfigError(f"{name}.pixel_gain: expected finite values > 0")
    return out


def noise_variance(signal: torch.Tensor, exposure: torch.Tensor, noise: Mapping[str, Any]) -> torch.Tensor:
    """Variance of a sensor signal under the Poisson-Gaussian model: ``K (s + k D t) + k sigma_R^2``.

    ``k = 2`` when ``noise["dark_frame"]`` (a dark frame was subtracted, seed 004 eq. 1), else 1.

    Args:
        signal: signal ``s`` in the units of ``g`` (observed ``g(Z)`` or the expected ``a t E``), >= 0.
        exposure: exposure times broadcastable to ``signal``.
        noise: parameters (see :func:`check_noise`).

    Returns:
        variance, broadcast shape, > 0 where ``read > 0`` or ``s > 0``.

    Example:
        >>> noise_variance(torch.tensor([0.0, 0.5]), torch.tensor(1.0), {"gain": 0.01, "read": 0.1})
        tensor([0.0100, 0.0150])
    """
    k = 2.0 if noise.get("dark_frame", False) else 1.0
    return noise["gain"] * (signal.clamp_min(0.0) + k * noise.get("dark", 0.0) * exposure) + k * noise["read"] ** 2


def _quantisation_variance(slope: torch.Tensor, levels: int) -> torch.Tensor:
    """Variance of ``g(Z)`` from rounding ``Z`` to ``levels`` levels: ``(g'(Z) / (L - 1))^2 / 12``."""
    return (slope / (levels - 1)) ** 2 / 12.0


def weights_tsin(values: torch.Tensor, linear: torch.Tensor, slope: torch.Tensor, exposure: torch.Tensor, *,
                 noise: Mapping[str, Any] | None = None, levels: int = 256) -> torch.Tensor:
    """Tsin et al.'s weight: the inverse standard deviation of the pixel value, ``w = 1 / sigma(Z)`` (eq. 3.24).

    ``sigma^2(Z) = sigma^2(X) / g'(Z)^2 + 1 / (12 (L - 1)^2)``: the sensor noise (:func:`noise_variance` of
    ``X = g(Z)``) seen through the response, plus quantisation. Without ``noise`` only quantisation is left and
    the weight is the same for every unclipped value. 0 at clipped values.

    Args:
        values: ``Z`` in [0, 1]; linear: ``g(Z)``; slope: ``g'(Z)``; exposure: broadcastable times.
        noise: sensor parameters (see the module docstring) or None.
        levels: quantisation levels of ``Z`` (256 for 8-bit images).

    Returns:
        weights, broadcast shape, >= 0.

    References:
        Y. Tsin, V. Ramesh, T. Kanade, "Statistical calibration of CCD imaging process", ICCV 2001; seed 002
        eq. 3.24.

    Example:
        >>> z = torch.tensor([0.0, 0.3, 0.6])
        >>> weights_tsin(z, z, torch.ones(3), torch.tensor(1.0)) / (255 * math.sqrt(12))
        tensor([0., 1., 1.])
    """
    var_z = torch.full_like(values, 1.0 / (12.0 * (levels - 1) ** 2))
    if noise is not None:
        var_z = var_z + noise_variance(linear, exposure, noise) / _slope_floor(slope) ** 2
    w = torch.rsqrt(var_z)
    return torch.where(unclipped(values), w, torch.zeros_like(w))


def weights_kirk_andersen(values: torch.Tensor, linear: torch.Tensor, slope: torch.Tensor, exposure: torch.Tensor,
                          *, noise: Mapping[str, Any] | None = None, levels: int = 256) -> torch.Tensor:
    """Kirk & Andersen's ML weight ``w = 1 / sigma^2(X / t) = t^2 / sigma^2(X)`` (eq. 3.25).

    ``sigma^2(X) = sigma^2_noise(X) + (g'(Z) / (L - 1))^2 / 12``, the sensor noise of the observed ``X = g(Z)``
    (:func:`noise_variance`) plus quantisation through the response (``t^2 sigma^2(Z) g'(Z)^2`` of eq. 3.25).
    Without ``noise``: ``12 (L - 1)^2 t^2 / g'(Z)^2``. 0 at clipped values.

    Args:
        values: ``Z`` in [0, 1]; linear: ``g(Z)``; slope: ``g'(Z)``; exposure: broadcastable times ``t``.
        noise: sensor parameters (see the module docstring) or None.
        levels: quantisation levels of ``Z``.

    Returns:
        weights, broadcast shape, >= 0.

    References:
        K. Kirk and J. F. Andersen, "Noise characterization of weighting schemes for combination of multiple
        exposures", BMVC 2006; seed 002 eq. 3.25.

    Example:
        >>> z = torch.tensor([0.5, 0.5])
        >>> w = weights_kirk_andersen(z, z, torch.ones(2), torch.tensor([1.0, 2.0]), noise={"gain": 0, "read": 1})
        >>> (w / w[0]).round(decimals=4).tolist()
        [1.0, 4.0]
    """
    var = _quantisation_variance(slope, levels)
    if noise is not None:
        var = var + noise_variance(linear, exposure, noise)
    w = exposure * exposure / var.clamp_min(torch.finfo(var.dtype).tiny)
    return torch.where(unclipped(values), w, torch.zeros_like(w))


def weights_granados(values: torch.Tensor, signal: torch.Tensor, exposure: torch.Tensor, *,
                     noise: Mapping[str, Any], pixel_gain: torch.Tensor | None = None) -> torch.Tensor:
    """Granados et al.'s noise-optimal weight (seed 004 eq. 1): ``w = 1 / sigma^2(X_i)`` of the estimate
    ``X_i = s_i / (a t_i)``,

        ``w = (a t)^2 / (K (s + k D t) + k sigma_R^2)``,  ``s = a t mu_x``,

    with camera gain ``K``, read noise ``sigma_R``, dark current ``D``, per-pixel gain ``a`` and ``k = 2`` after
    dark-frame subtraction (else 1). Granados et al. evaluate the variance at the *expected* signal of the current
    irradiance estimate ``mu_x`` (not the noisy observation), iterating estimate and weights; the merges do so
    (``iterations``). 0 at clipped values.

    Args:
        values: ``Z`` in [0, 1] (for the clipping test).
        signal: signal ``s`` in units of ``g``: ``a t E`` of the current estimate (or ``g(Z)`` to start).
        exposure: broadcastable times ``t``.
        noise: sensor parameters (required; see :func:`check_noise`).
        pixel_gain: per-pixel gain ``a`` broadcastable to ``values`` (None: 1).

    Returns:
        weights, broadcast shape, >= 0.

    References:
        M. Granados, B. Ajdin, M. Wand, C. Theobalt, H.-P. Seidel, H. P. A. Lensch, "Optimal HDR reconstruction
        with linear digital cameras", CVPR 2010; seed 004 eq. 1-2.

    Example:
        >>> z = torch.tensor([0.5, 0.5])
        >>> w = weights_granados(z, torch.tensor([0.2, 0.4]), torch.tensor([1.0, 2.0]), noise={"gain": 0.1, "read": 0})
        >>> w.round().tolist()
        [50.0, 100.0]
    """
    at = exposure if pixel_gain is None else pixel_gain * exposure
    var = noise_variance(signal, exposure, noise)
    w = at * at / var.clamp_min(torch.finfo(var.dtype).tiny)
    return torch.where(unclipped(values), w, torch.zeros_like(w))


def _frame_times(values: torch.Tensor, exposure: torch.Tensor) -> torch.Tensor:
    if values.dim() != 5 or exposure.dim() != 2 or exposure.shape != values.shape[:2]:
        raise ShapeError(f"values, exposure: expected (B, N, C, H, W) and (B, N), got {tuple(values.shape)} and "
                         f"{tuple(exposure.shape)}")
    return exposure.to(values.dtype)[:, :, None, None, None]


def weights_madden(values: torch.Tensor, exposure: torch.Tensor, *, usable: torch.Tensor | None = None
                   ) -> torch.Tensor:
    """Madden's winner-take-all: weight 1 for the longest exposure that is unclipped at the pixel, 0 for the rest.

    ``(B, N, C, H, W), (B, N) -> (B, N, C, H, W)``. Frames of equal exposure tie and share the weight.

    Args:
        values: stack ``Z`` in [0, 1].
        exposure: ``(B, N)`` times.
        usable: optional bool, broadcastable to ``values``: frames allowed to win (default :func:`unclipped`).

    Returns:
        0/1 weights, dtype of ``values``; all 0 where no frame is usable.

    Raises:
        ShapeError: ``values`` not ``(B, N, C, H, W)`` or ``exposure`` not ``(B, N)``.

    References:
        B. C. Madden, "Extended intensity range imaging", Tech. report, U. Pennsylvania, 1993; seed 002
        section 3.3.2.2.

    Example:
        >>> z = torch.tensor([0.3, 0.8, 1.0]).view(1, 3, 1, 1, 1)
        >>> weights_madden(z, torch.tensor([[1.0, 4.0, 16.0]])).flatten().tolist()
        [0.0, 1.0, 0.0]
    """
    t = _frame_times(values, exposure)
    ok = unclipped(values) if usable is None else usable & unclipped(values)
    tt = torch.where(ok, t.expand_as(values), torch.zeros_like(values))
    best = tt.amax(dim=1, keepdim=True)
    return (ok & (tt >= best)).to(values.dtype)


def weights_tocci(values: torch.Tensor, exposure: torch.Tensor, *, usable: torch.Tensor | None = None,
                  low: float = 0.8) -> torch.Tensor:
    """Tocci et al.'s blended winner-take-all: the longest usable exposure wins, blended near its clipping point.

    ``(B, N, C, H, W), (B, N) -> (B, N, C, H, W)``. Frames are taken from the longest exposure to the shortest;
    each has a trust ``r = clamp((1 - Z) / (1 - low), 0, 1)`` (1 up to ``low``, falling linearly to 0 at
    saturation; 0 where not usable) and receives what the longer frames left over:
    ``w_n = r_n prod_{longer m} (1 - r_m)``. Below ``low`` in the longest frame this is Madden's rule; between
    ``low`` and 1 the estimate blends smoothly into the next shorter frame (no banding at the transitions).
    Equal exposures are ordered by frame index. The weights sum to at most 1.

    Args:
        values: stack ``Z`` in [0, 1].
        exposure: ``(B, N)`` times.
        usable: optional bool, broadcastable to ``values`` (default :func:`unclipped`).
        low: start of the blending ramp, in [0, 1).

    Returns:
        weights in [0, 1], dtype of ``values``.

    Raises:
        ShapeError: bad shapes. ConfigError: ``low`` outside [0, 1).

    References:
        M. D. Tocci, C. Kiser, N. Tocci, P. Sen, "A versatile HDR video production system", SIGGRAPH 2011; seed 002
        section 3.3.2.2.

    Example:
        >>> z = torch.tensor([0.3, 0.9, 1.0]).view(1, 3, 1, 1, 1)  # the 4 s frame is half way up its ramp
        >>> weights_tocci(z, torch.tensor([[1.0, 4.0, 16.0]])).flatten().round(decimals=4).tolist()
        [0.5, 0.5, 0.0]
    """
    low = check_positive(low, "low", allow_zero=True)
    if low >= 1.0:
        raise ConfigError(f"low: expected a number in [0, 1), got {low!r}")
    _frame_times(values, exposure)  # shape check
    ok = unclipped(values) if usable is None else usable & unclipped(values)
    trust = ((1.0 - values) / (1.0 - low)).clamp(0.0, 1.0)
    trust = torch.where(ok, trust, torch.zeros_like(trust))
    b, n = exposure.shape
    order = torch.argsort(exposure.detach(), dim=1, descending=True, stable=True)  # (B, N), longest first
    idx = order.view(b, n, 1, 1, 1).expand_as(trust)
    r = torch.gather(trust, 1, idx)
    left = torch.cumprod(1.0 - r, dim=1)
    left = torch.cat([torch.ones_like(left[:, :1]), left[:, :-1]], dim=1)
    w_sorted = r * left
    return torch.zeros_like(w_sorted).scatter(1, idx, w_sorted)


def response_at(response: torch.Tensor, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``g(Z)`` and ``g'(Z)`` of an inverse-response LUT (linear interpolation between the ``L`` levels).

    ``(B, C, L) or (C, L), (B, N, C, H, W) -> (B, N, C, H, W), (B, N, C, H, W)``. ``g'`` is the slope of the LUT
    segment holding ``Z`` (the last segment at ``Z = 1``).

    Example:
        >>> g = torch.linspace(0, 1, 5).pow(2).expand(1, 5)
        >>> lin, slope = response_at(g, torch.tensor([0.375]).view(1, 1, 1, 1, 1))
        >>> float(lin), float(slope)
        (0.15625, 0.75)
    """
    b, n, c = values.shape[:3]
    lut = response if response.dim() == 3 else response.unsqueeze(0)
    lut = lut.to(values.dtype).expand(b, c, lut.shape[-1])
    levels = lut.shape[-1]
    pos = values.clamp(0.0, 1.0) * (levels - 1)
    lo = pos.detach().floor().clamp(0, levels - 2)
    frac = pos - lo
    lo_i = lo.long().flatten(3)  # (B, N, C, HW)
    table = lut.unsqueeze(1).expand(b, n, c, levels)
    g0 = torch.gather(table, 3, lo_i)
    g1 = torch.gather(table, 3, lo_i + 1)
    d = (g1 - g0).view_as(values)
    return g0.view_as(values) + frac * d, d * (levels - 1)


def _base_weights(name: str, z: torch.Tensor, lin: torch.Tensor | None, slope: torch.Tensor | None,
                  t: torch.Tensor, *, noise: dict | None, levels: int, usable: torch.Tensor | None,
                  signal: torch.Tensor | None, pixel_gain: torch.Tensor | None) -> torch.Tensor:
    """Dispatch on evaluated quantities (shapes ``(B, N, C, h, w)``; ``t`` ``(B, N, 1, 1, 1)``)."""
    if name == "hat":
        return weights_hat(z)
    if name == "opencv":
        return weights_opencv(z)
    if name == "gaussian":
        return weights_gaussian(z)
    if name == "broad_hat":
        return weights_broad_hat(z)
    if name == "mann_picard":
        return weights_mann_picard(z, slope)
    if name == "mitsunaga_nayar":
        return weights_mitsunaga_nayar(z, lin, slope)
    if name == "robertson":
        return weights_robertson(z, t)
    if name == "tsin":
        return weights_tsin(z, lin, slope, t, noise=noise, levels=levels)
    if name == "kirk_andersen":
        return weights_kirk_andersen(z, lin, slope, t, noise=noise, levels=levels)
    if name == "granados":
        return weights_granados(z, lin if signal is None else signal, t, noise=noise, pixel_gain=pixel_gain)
    texp = t.flatten(1)
    if name == "madden":
        return weights_madden(z, texp, usable=usable)
    return weights_tocci(z, texp, usable=usable)


def merge_weights(values: torch.Tensor, *, weights: str = "hat", exposure: torch.Tensor | None = None,
                  response: torch.Tensor | None = None, noise: Mapping[str, Any] | None = None) -> torch.Tensor:
    """Evaluate a named weighting function (one of :data:`MERGE_WEIGHTS`) on pixel values.

    Value-only weightings (``hat``, ``opencv``, ``gaussian``, ``broad_hat``; ``robertson`` without ``exposure``)
    take values of any shape. The others need a stack ``(B, N, C, H, W)`` with ``exposure`` ``(B, N)`` and / or the
    inverse ``response`` ``(B, C, L)`` / ``(C, L)`` and ``noise`` (``granados``: evaluated at the observed signal,
    i.e. the first iteration of the merges). Raw weights, not normalised over frames; the merges (and
    :func:`~torchhdr.merge.frame_weights`) add masks, shared weights and clip handling.

    Args:
        values: pixel values in [0, 1].
        weights: name.
        exposure, response, noise: what the weighting depends on (see the module docstring).

    Returns:
        weights, shape of ``values``, >= 0.

    Raises:
        ConfigError: unknown ``weights``, or a required ``exposure`` / ``response`` / ``noise`` missing.
        ShapeError: a stack-based weighting on values that are not ``(B, N, C, H, W)``.

    Example:
        >>> merge_weights(torch.tensor([0.5]), weights="hat")
        tensor([0.5000])
    """
    check_choice(weights, "weights", MERGE_WEIGHTS)
    if weights in ("hat", "opencv", "gaussian", "broad_hat") or (weights == "robertson" and exposure is None):
        return _base_weights(weights, values, None, None, None, noise=None, levels=256, usable=None, signal=None,
                             pixel_gain=None)
    if exposure is None:
        raise ConfigError(f"weights={weights!r}: needs exposure times")
    if weights in _RESPONSE_WEIGHTS and response is None:
        raise ConfigError(f"weights={weights!r}: needs the inverse response")
    noise = check_noise(noise)
    if weights == "granados" and noise is None:
        raise ConfigError("weights='granados': needs noise parameters {gain, read[, dark, dark_frame]}")
    t = _frame_times(values, exposure)
    lin = slope = None
    levels = 256
    if response is not None:
        lin, slope = response_at(response, values)
        levels = response.shape[-1]
    elif weights == "granados":
        raise ConfigError("weights='granados': needs the inverse response (signal g(Z))")
    a = None if noise is None or noise["pixel_gain"] is None else noise["pixel_gain"].unsqueeze(1)
    return _base_weights(weights, values, lin, slope, t, noise=noise, levels=levels, usable=None, signal=None,
                         pixel_gain=a)


def weight_floor(weights: str, dtype: torch.dtype = torch.float32) -> float:
    """The weight a named function gives to clipped values: merges treat ``w <= floor`` as "no information".

    0 for every weighting but ``"opencv"`` (its ``1e-6 / 255``).

    Example:
        >>> weight_floor("hat"), weight_floor("granados")
        (0.0, 0.0)
    """
    check_choice(weights, "weights", MERGE_WEIGHTS)
    if weights != "opencv":
        return 0.0
    return float(torch.tensor(_OPENCV_EPS, dtype=dtype) / 255.0)


def frame_weights(
    images: torch.Tensor,
    exposure: torch.Tensor,
    response: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    weights: str = "hat",
    weight_mode: str = "channel",
    clip_mode: str = "channel",
    noise: Mapping[str, Any] | None = None,
    iterations: int = 3,
    estimator: str = "linear",
) -> torch.Tensor:
    """The normalised per-frame weights a merge uses: ``W_n / sum_m W_m`` for every pixel.

    ``(B, N, C, H, W), (B, N), (B, C, L)[, mask] -> (B, N, 1 or C, H, W)`` (1 for the shared modes with
    ``clip_mode="channel"`` and no per-channel mask). Same arguments and rules as the merges (masks, clip handling, Granados iterations at
    the merge's estimate, the Robertson estimator's ``t^2``); 0 where no frame has weight. For inspection (the
    ``torchhdr run --save weights`` maps) and for custom merges.

    Args:
        images, exposure, response, mask: as for :func:`~torchhdr.merge.linear.merge_linear`.
        weights, weight_mode, clip_mode, noise, iterations: as for the merges.
        estimator: ``"linear"`` (merge.linear), ``"log"`` (merge.debevec) or ``"robertson"`` (merge.robertson).

    Returns:
        weights in [0, 1], dtype of ``images`` (float32 for uint8 codes).

    Raises:
        The errors of the merges; ConfigError: unknown ``estimator``.

    Example:
        >>> g = torch.linspace(0, 1, 256).expand(3, 256)
        >>> z = torch.tensor([0.2, 0.6]).view(1, 2, 1, 1, 1).expand(1, 2, 3, 1, 1)
        >>> frame_weights(z, torch.tensor([[1.0, 3.0]]), g)[0, :, 0, 0, 0]  # hat weights 0.2 and 0.4
        tensor([0.3333, 0.6667])
    """
    from ._engine import (
        MERGE_ESTIMATORS,
        check_merge_args,
        check_merge_inputs,
        general_merge,
    )
    from ..core.numerics import codes_to_float

    check_choice(estimator, "estimator", MERGE_ESTIMATORS)
    noise = check_merge_args(weights, weight_mode, clip_mode, noise, iterations)
    lut, mask = check_merge_inputs(images, exposure, response, mask, weights, weight_mode)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    _, _, w = general_merge(images, exposure, lut, weights=weights, weight_mode=weight_mode, clip_mode=clip_mode,
                            mask=mask, estimator=estimator, noise=noise, iterations=iterations, return_weights=True)
    return w


@register_op(
    "merge.weights",
    inputs=("images", "exposure", "response"),
    optional_inputs=("mask",),
    outputs=("weights",),
    function=frame_weights,
    differentiable=True,
    compilable=False,
    deterministic=True,
    codes=True,
)
class FrameWeights(HDROp):
    """Per-frame merge weight maps (module form of :func:`frame_weights`), written to the ``weights`` key.

    ``forward(images, exposure, response, mask=None) -> weights (B, N, 1 or C, H, W)``. ``torchhdr run
    --save weights`` inserts this step (with the merge step's arguments) when a pipeline has none.

    Example:
        >>> FrameWeights(weights="granados", noise={"gain": 0.01, "read": 0.002}).get_config()["weights"]
        'granados'
    """

    def __init__(self, *, weights: str = "hat", weight_mode: str = "channel", clip_mode: str = "channel",
                 noise: Mapping[str, Any] | None = None, iterations: int = 3, estimator: str = "linear") -> None:
        super().__init__()
        from ._engine import MERGE_ESTIMATORS, check_merge_args

        check_merge_args(weights, weight_mode, clip_mode, noise, iterations)
        check_choice(estimator, "estimator", MERGE_ESTIMATORS)
        self.kwargs = {"weights": weights, "weight_mode": weight_mode, "clip_mode": clip_mode, "noise": noise,
                       "iterations": iterations, "estimator": estimator}
        self._store_config(**self.kwargs)

    def forward(self, images: torch.Tensor, exposure: torch.Tensor, response: torch.Tensor,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        return frame_weights(images, exposure, response, mask, **self.kwargs)
