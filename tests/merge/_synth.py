"""Small synthetic stacks with known radiance and response, shared by the merge tests."""

from __future__ import annotations

import torch


def gamma_lut(levels: int = 256, gamma: float = 2.2, *, channels: int = 3, g0: float = 0.0,
              dtype=torch.float64, device="cpu") -> torch.Tensor:
    """Inverse response ``g(z) = g0 + (1 - g0) z ** gamma`` as a ``(C, L)`` LUT (channel c scaled by 1 + c / 10)."""
    z = torch.linspace(0, 1, levels, dtype=torch.float64)
    g = g0 + (1 - g0) * z.pow(gamma)
    scale = 1 + torch.arange(channels, dtype=torch.float64).view(channels, 1) / 10
    return (g.view(1, levels) * scale).to(dtype=dtype, device=device)


def forward_gamma(x: torch.Tensor, gamma: float = 2.2, channels: int = 3) -> torch.Tensor:
    """Pixel values of exposures ``x`` (..., C, H, W) for :func:`gamma_lut` (g0 = 0), clipped to [0, 1]."""
    scale = 1 + torch.arange(channels, dtype=x.dtype, device=x.device).view(channels, 1, 1) / 10
    return (x / scale).clamp(0, 1).pow(1 / gamma)


def make_stack(radiance: torch.Tensor, times: torch.Tensor, *, gamma: float = 2.2, quantize: bool = True):
    """Stack ``(B, N, C, H, W)`` of ``radiance (B, C, H, W)`` seen at ``times (B, N)`` through :func:`forward_gamma`."""
    x = radiance.unsqueeze(1) * times[:, :, None, None, None]
    z = forward_gamma(x, gamma, radiance.shape[1])
    if quantize:
        z = torch.round(z * 255) / 255
    return z


def log_uniform(shape, low: float, high: float, generator: torch.Generator, dtype=torch.float64) -> torch.Tensor:
    u = torch.rand(shape, generator=generator, dtype=torch.float64)
    return torch.exp(torch.log(torch.tensor(low)) + u * (torch.log(torch.tensor(high / low)))).to(dtype)
