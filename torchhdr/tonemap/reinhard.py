"""Reinhard et al. 2002 global photographic tone reproduction operator."""

from __future__ import annotations

import math

import torch

from ..color.luminance import luminance
from ..core.checks import check_image, check_positive
from ..core.errors import ConfigError, ShapeError
from ..core.numerics import accum_dtype
from ..core.registry import HDROp, register_op
from ._common import check_gamma, encode_display, row_blocks

__all__ = ["TonemapReinhard2002", "reinhard2002_statistics", "tonemap_reinhard2002"]


def _check_white(white: object) -> float | None:
    if white is None:
        return None
    if isinstance(white, bool) or not isinstance(white, (int, float)) or not (float(white) > 0):
        raise ConfigError(f"white: expected None, a number > 0 or inf, got {white!r}")
    return float(white)


def reinhard2002_statistics(
    lum: torch.Tensor, *, key: float = 0.18, delta: float = 1e-6, block: int | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-image statistics of the operator: maximum luminance, log-average luminance and the key scale.

    ``(B, 1, H, W) -> (B,), (B,), (B,)``: ``L_max``, ``L_avg = exp(mean(log(L_w + delta L_max)))`` (eq. 1 with
    ``delta`` relative to ``L_max``; floored at ``tiny`` so an all-black image gives finite values) and the scale
    ``key / L_avg`` of eq. 2. Vectorised over the batch; the log-average runs over blocks of rows.

    Example:
        >>> lmax, lavg, scale = reinhard2002_statistics(torch.full((1, 1, 4, 4), 2.0))
        >>> float(lmax), round(float(lavg), 4), round(float(scale), 4)
        (2.0, 2.0, 0.09)
    """
    b, _, h, w = lum.shape
    lmax = lum.amax(dim=(1, 2, 3))
    tiny = torch.finfo(lum.dtype).tiny
    d = (lmax * delta).clamp_min(tiny).view(b, 1, 1, 1)
    total = torch.zeros(b, dtype=torch.float64, device=lum.device)
    for r0, r1 in row_blocks(lum, b * w, block):
        total = total + torch.log(lum[:, :, r0:r1] + d).sum(dim=(1, 2, 3), dtype=torch.float64)
    lavg = torch.exp(total / max(1, h * w)).to(lum.dtype).clamp_min(tiny)
    return lmax, lavg, key / lavg


def tonemap_reinhard2002(
    radiance: torch.Tensor,
    *,
    key: float = 0.18,
    white: float | None = None,
    gamma: str | float | None = "srgb",
    delta: float = 1e-6,
) -> torch.Tensor:
    """Reinhard et al.'s global photographic operator: key scaling and the burn-out curve, per image.

    ``(B, C, H, W) -> (B, C, H, W)`` in [0, 1]. With the world luminance ``L_w`` (Rec. 709 weights for RGB, the
    channel itself for grey), per image:

    * log-average luminance ``L_avg = exp(mean(log(delta L_max + L_w)))`` (eq. 1; ``delta`` is taken relative to the
      image's maximum luminance ``L_max`` so that the operator is exactly scale-invariant),
    * scaled luminance ``L = key / L_avg * L_w`` (eq. 2),
    * display luminance ``L_d = L (1 + L / L_white^2) / (1 + L)`` (eq. 4),
    * colour by scaling RGB with ``L_d / L_w``, clipping to [0, 1] and encoding with ``gamma``.

    ``L_d / L_w`` is evaluated in a form without the division by ``L_w``, so black pixels stay exactly black and no
    NaN can arise; statistics are per image (vectorised over B). With ``white=None`` the output does not change when
    the radiance is multiplied by a constant.

    Args:
        radiance: scene-linear radiance ``(B, C, H, W)``, ``C`` in (1, 3), finite, >= 0.
        key: the key value ``a`` the log-average luminance maps to (0.18 = middle grey; > 0).
        white: ``L_white`` in units of the scaled luminance ``L``: the smallest value mapped to white. None uses
            the largest ``L`` of each image (Reinhard's default), ``float('inf')`` gives eq. 3 ``L / (1 + L)``.
        gamma: display encoding after tone mapping: ``"srgb"``, a power-law gamma (> 0), or None (linear output).
        delta: relative offset inside the log-average (>= 0), guarding against black pixels.

    Returns:
        display image ``(B, C, H, W)`` in [0, 1], dtype of ``radiance`` (float16/bfloat16 computed in float32).

    Raises:
        DTypeError: ``radiance`` is not floating point.
        ShapeError: ``radiance`` is not ``(B, C, H, W)`` with 1 or 3 channels.
        ValueRangeError: NaN/Inf or negative radiance.
        ConfigError: bad ``key``, ``white``, ``gamma`` or ``delta``.

    References:
        E. Reinhard, M. Stark, P. Shirley and J. Ferwerda, "Photographic Tone Reproduction for Digital Images",
        SIGGRAPH 2002, eq. 1-4 (the same log-average appears in seed 003, eq. 15).

    Example:
        >>> hdr = torch.rand(2, 3, 8, 8) * torch.tensor([1.0, 100.0]).view(2, 1, 1, 1)
        >>> ldr = tonemap_reinhard2002(hdr)
        >>> ldr.shape, bool(ldr.min() >= 0), bool(ldr.max() <= 1)
        (torch.Size([2, 3, 8, 8]), True, True)
        >>> torch.allclose(tonemap_reinhard2002(hdr * 4), ldr, atol=1e-5)  # scale-invariant
        True
    """
    key_v = check_positive(key, "key")
    white_v = _check_white(white)
    gamma_v = check_gamma(gamma, "gamma")
    delta_v = check_positive(delta, "delta", allow_zero=True)
    check_image(radiance, "radiance")  # float, 4-D, one aminmax pass for NaN / Inf / negatives
    b, c, h, w = radiance.shape
    if c not in (1, 3):
        raise ShapeError(f"radiance: expected 1 or 3 channels, got {c} in shape {tuple(radiance.shape)}")
    dt = accum_dtype(radiance.dtype)
    dev = radiance.device
    ldr = torch.empty_like(radiance, memory_format=torch.contiguous_format)
    if radiance.numel() == 0:
        return ldr

    # pass 1: world luminance (blocks of rows into one (B, 1, H, W) buffer)
    lum = torch.empty((b, 1, h, w), dtype=dt, device=dev)
    for r0, r1 in row_blocks(radiance, b * c * w):
        lum[:, :, r0:r1] = luminance(radiance[:, :, r0:r1].to(dt))
    # pass 2: per-image statistics
    lmax, _, scale = reinhard2002_statistics(lum, key=key_v, delta=delta_v)
    # Work with u = L_w / L_max in [0, 1] and s = scale * L_max in [key / (1 + delta), key / delta], so that no
    # coefficient depends on the absolute radiance level:  L_d / L_w = (s / L_max) (1 + u k) / (1 + s u)  with
    # k = s / L_white^2 (L_white = s when white is None). Coefficients are formed in float64 and clamped to dt.
    lmax64 = lmax.to(torch.float64)
    s = scale.to(torch.float64) * lmax64
    inv_lmax = torch.where(lmax64 > 0, 1.0 / lmax64.clamp_min(1e-300), torch.zeros_like(lmax64))
    if white_v is None:
        k = 1.0 / s
    elif math.isinf(white_v):
        k = torch.zeros_like(s)
    else:
        k = s / (white_v * white_v)
    big = torch.finfo(dt).max

    def coef(x: torch.Tensor) -> torch.Tensor:
        return x.clamp(-big, big).to(dt).view(b, 1, 1, 1)

    inv_l, s_c, k_c, out_c = coef(inv_lmax), coef(s), coef(k), coef(s * inv_lmax)
    one = torch.ones((), dtype=dt, device=dev)
    # pass 3: display values, blocks of rows written into the output
    for r0, r1 in row_blocks(radiance, b * c * w):
        u = lum[:, :, r0:r1] * inv_l
        ratio = torch.addcmul(one, u, k_c) / torch.addcmul(one, u, s_c)
        out = radiance[:, :, r0:r1].to(dt) * (ratio * out_c)
        out = encode_display(out.clamp(0.0, 1.0), gamma_v)
        ldr[:, :, r0:r1] = out
    return ldr


@register_op(
    "tonemap.reinhard2002",
    inputs=("radiance",),
    outputs=("ldr",),
    function=tonemap_reinhard2002,
    differentiable=True,
    compilable=False,
    deterministic=True,
)
class TonemapReinhard2002(HDROp):
    """Reinhard et al. 2002 global photographic tone mapping (module form of :func:`tonemap_reinhard2002`).

    Example:
        >>> TonemapReinhard2002(key=0.36).get_config()
        {'key': 0.36, 'white': None, 'gamma': 'srgb', 'delta': 1e-06}
    """

    def __init__(
        self, *, key: float = 0.18, white: float | None = None, gamma: str | float | None = "srgb", delta: float = 1e-6
    ) -> None:
        super().__init__()
        check_positive(key, "key")
        _check_white(white)
        check_gamma(gamma, "gamma")
        check_positive(delta, "delta", allow_zero=True)
        self.key, self.white, self.gamma, self.delta = key, white, gamma, delta
        self._store_config(key=key, white=white, gamma=gamma, delta=delta)

    def forward(self, radiance: torch.Tensor) -> torch.Tensor:
        return tonemap_reinhard2002(radiance, key=self.key, white=self.white, gamma=self.gamma, delta=self.delta)
