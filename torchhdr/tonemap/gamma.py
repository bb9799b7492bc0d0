"""Simple display encoding of radiance: exposure scale, clip to [0, 1], sRGB or power-law gamma."""

from __future__ import annotations

import torch

from ..core.checks import check_image, check_positive
from ..core.errors import ConfigError
from ..core.numerics import accum_dtype
from ..core.registry import HDROp, register_op
from ._common import check_gamma, encode_display, row_blocks

__all__ = ["TonemapGamma", "tonemap_gamma"]


def _check_exposure_arg(exposure: object) -> float | str:
    if exposure == "auto":
        return "auto"
    if isinstance(exposure, bool) or not isinstance(exposure, (int, float)):
        raise ConfigError(f"exposure: expected 'auto' or a finite number > 0, got {exposure!r}")
    return check_positive(exposure, "exposure")


def tonemap_gamma(
    radiance: torch.Tensor, *, exposure: float | str = 1.0, gamma: str | float | None = "srgb"
) -> torch.Tensor:
    """Display-encode radiance: multiply by an exposure factor, clip to [0, 1], encode with ``gamma``.

    ``(B, C, H, W) -> (B, C, H, W)`` in [0, 1]. ``exposure="auto"`` divides each image by its own maximum value
    (over channels and pixels; vectorised over B), so nothing clips; an all-black image stays black.

    Args:
        radiance: scene-linear radiance ``(B, C, H, W)``, finite, >= 0.
        exposure: a factor > 0, or ``"auto"`` (per-image ``1 / max``).
        gamma: ``"srgb"``, a power-law gamma (> 0), or None (linear output).

    Returns:
        display image ``(B, C, H, W)`` in [0, 1], dtype of ``radiance``.

    Raises:
        DTypeError: ``radiance`` is not floating point.
        ShapeError: ``radiance`` is not 4-D.
        ValueRangeError: NaN/Inf or negative radiance.
        ConfigError: bad ``exposure`` or ``gamma``.

    References:
        IEC 61966-2-1:1999 (sRGB transfer curve).

    Example:
        >>> tonemap_gamma(torch.tensor([0.0, 0.5, 2.0]).view(1, 1, 1, 3), exposure="auto", gamma=None)
        tensor([[[[0.0000, 0.2500, 1.0000]]]])
    """
    exposure_v = _check_exposure_arg(exposure)
    gamma_v = check_gamma(gamma, "gamma")
    check_image(radiance, "radiance")  # float, 4-D, one aminmax pass for NaN / Inf / negatives
    b, c, _, w = radiance.shape
    dt = accum_dtype(radiance.dtype)
    ldr = torch.empty_like(radiance, memory_format=torch.contiguous_format)
    if radiance.numel() == 0:
        return ldr
    if exposure_v == "auto":
        peak = radiance.amax(dim=(1, 2, 3)).to(dt)
        factor = torch.where(peak > 0, 1.0 / peak.clamp_min(torch.finfo(dt).tiny), torch.zeros_like(peak))
        factor = factor.clamp_max(torch.finfo(dt).max).view(b, 1, 1, 1)
    else:
        factor = torch.tensor(exposure_v, dtype=dt, device=radiance.device)
    for r0, r1 in row_blocks(radiance, b * c * w):
        out = (radiance[:, :, r0:r1].to(dt) * factor).clamp(0.0, 1.0)
        ldr[:, :, r0:r1] = encode_display(out, gamma_v)
    return ldr


@register_op(
    "tonemap.gamma",
    inputs=("radiance",),
    outputs=("ldr",),
    function=tonemap_gamma,
    differentiable=True,
    compilable=False,
    deterministic=True,
)
class TonemapGamma(HDROp):
    """Exposure scale + clip + sRGB / gamma display encoding (module form of :func:`tonemap_gamma`).

    Example:
        >>> TonemapGamma(exposure="auto", gamma=2.2).get_config()
        {'exposure': 'auto', 'gamma': 2.2}
    """

    def __init__(self, *, exposure: float | str = 1.0, gamma: str | float | None = "srgb") -> None:
        super().__init__()
        _check_exposure_arg(exposure)
        check_gamma(gamma, "gamma")
        self.exposure, self.gamma = exposure, gamma
        self._store_config(exposure=exposure, gamma=gamma)

    def forward(self, radiance: torch.Tensor) -> torch.Tensor:
        return tonemap_gamma(radiance, exposure=self.exposure, gamma=self.gamma)
