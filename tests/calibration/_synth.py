"""Synthetic exposure stacks with a known camera response, for the calibration tests (no torchhdr.testing dependency)."""

from __future__ import annotations

import numpy as np
import torch

LEVELS = 256


def crf_forward(x: np.ndarray, channel: int) -> np.ndarray:
    """Three test response curves f: [0, 1] -> [0, 1], f(0) = 0, f(1) = 1 (gamma 2.2, film-like, sigmoid)."""
    x = np.clip(x, 0.0, 1.0)
    if channel == 0:
        return x ** (1 / 2.2)
    if channel == 1:
        return (1 - np.exp(-4 * x)) / (1 - np.exp(-4))
    s = lambda v: 1 / (1 + np.exp(-v))  # noqa: E731
    return (s(8 * (np.sqrt(x) - 0.5)) - s(-4)) / (s(4) - s(-4))


def true_inverse(levels: int = LEVELS) -> np.ndarray:
    """Inverse responses g(z_i) at z_i = i / (L - 1), shape (3, L), g(1) = 1."""
    xs = np.linspace(0, 1, 200001)
    z = np.linspace(0, 1, levels)
    return np.stack([np.interp(z, crf_forward(xs, c), xs) for c in range(3)])


def synthetic_stack(
    height: int = 48, width: int = 64, times=(1 / 16, 1 / 4, 1.0, 4.0), seed: int = 0, noise: float = 0.5,
    decades: float = 3.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random scene, log-uniform over ``decades`` below 1, imaged through :func:`crf_forward`.

    Returns ``(uint8 stack (N, H, W, 3), times (N,) float32)``.
    """
    rng = np.random.default_rng(seed)
    coarse = rng.random((3, height // 8 + 2, width // 8 + 2))
    field = torch.nn.functional.interpolate(
        torch.from_numpy(coarse)[None], size=(height, width), mode="bicubic", align_corners=True
    )[0].numpy()
    # rank transform per channel -> uniform in (0, 1) -> log-uniform radiance in [10^-decades, 1]
    u = np.empty_like(field)
    for c in range(3):
        r = field[c].ravel().argsort().argsort()
        u[c] = ((r + 0.5) / r.size).reshape(height, width)
    radiance = 10.0 ** (decades * (u - 1.0))  # (3, H, W)
    frames = []
    for t in times:
        z = np.stack([crf_forward(radiance[c] * t, c) for c in range(3)], axis=-1) * 255.0
        z = z + rng.normal(0.0, noise, z.shape)
        frames.append(np.clip(np.round(z), 0, 255).astype(np.uint8))
    return np.stack(frames), np.asarray(times, dtype=np.float32)


def to_tensor(stack_u8: np.ndarray, dtype=torch.float32, device="cpu") -> torch.Tensor:
    """(N, H, W, C) uint8 -> (1, N, C, H, W) float in [0, 1]."""
    return torch.from_numpy(stack_u8).permute(0, 3, 1, 2).unsqueeze(0).to(device=device, dtype=dtype) / 255.0


def inverse_crf_rmse(estimate: np.ndarray, truth: np.ndarray) -> float:
    """DESIGN.md section 7: truth normalised to g(1) = 1, estimate scaled by its least-squares factor, RMSE over the
    levels z in [0, 1] per channel, then the mean. Both (C, L)."""
    truth = truth / truth[:, -1:]
    s = (estimate * truth).sum(1, keepdims=True) / (estimate * estimate).sum(1, keepdims=True)
    return float(np.sqrt(((s * estimate - truth) ** 2).mean(1)).mean())
