"""Small textured test images with known correspondences."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def texture(h: int, w: int, seed: int, *, c: int = 3, b: int = 1, dtype=torch.float32, device="cpu") -> torch.Tensor:
    """Band-limited random texture (uniform noise, 3x3 box blur) ``(b, c, h, w)`` in [0, 1]."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(b, c, h + 2, w + 2, generator=g, dtype=torch.float64)
    return F.avg_pool2d(x, 3, stride=1).to(dtype=dtype, device=device)


def rotated(src: torch.Tensor, degrees: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Target ``T(p) = S(R p)`` (rotation about the centre, bilinear) and the exact sub-pixel offsets (ox, oy)
    ``(H, W)`` float64 of every target pixel."""
    h, w = src.shape[-2:]
    th = math.radians(degrees)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    cx, cy = (w - 1) / 2, (h - 1) / 2
    sx = cx + math.cos(th) * (xs - cx) - math.sin(th) * (ys - cy)
    sy = cy + math.sin(th) * (xs - cx) + math.cos(th) * (ys - cy)
    grid = torch.stack([sx / (w - 1) * 2 - 1, sy / (h - 1) * 2 - 1], -1)[None].expand(src.shape[0], h, w, 2)
    tgt = F.grid_sample(src.double(), grid.to(src.device), mode="bilinear", align_corners=True)
    return tgt.to(src.dtype), sx - xs, sy - ys


def naive_cost(target: torch.Tensor, source: torch.Tensor, offsets: torch.Tensor, patch_size: int,
               weights: torch.Tensor | None = None) -> torch.Tensor:
    """Reference patch SSD by explicit loops over pixels (tiny images only): (1, C, H, W) -> (H, W) float64."""
    r = patch_size // 2
    _, _, h, w = target.shape
    hs, ws = source.shape[-2:]
    t, s = target[0].double(), source[0].double()
    out = torch.zeros(h, w, dtype=torch.float64)
    for y in range(h):
        for x in range(w):
            cx, cy = x + int(offsets[0, 0, y, x]), y + int(offsets[0, 1, y, x])
            acc = 0.0
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    qx, qy, sx, sy = x + dx, y + dy, cx + dx, cy + dy
                    if 0 <= qx < w and 0 <= qy < h and 0 <= sx < ws and 0 <= sy < hs:
                        wq = 1.0 if weights is None else float(weights[0, 0, qy, qx])
                        acc += wq * float(((t[:, qy, qx] - s[:, sy, sx]) ** 2).sum())
            out[y, x] = acc
    return out
