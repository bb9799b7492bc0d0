"""Tests of torchhdr.calibration.sampling: OpenCV grid positions, random locations, Grossberg histogram samples."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchhdr.calibration.sampling import (
    gather_samples,
    grid_points,
    sample_grid,
    sample_histogram,
    sample_random,
)
from torchhdr.core.errors import ConfigError, DTypeError, ShapeError, ValueRangeError

from ..conftest import need


def _opencv_grid(h: int, w: int, samples: int) -> list[tuple[int, int]]:
    """OpenCV's CalibrateDebevec grid loop written out with Python ints: (x, y) in push order."""
    x_points = int(math.sqrt(samples * w / h))
    y_points = samples // x_points
    step_x, step_y = w // x_points, h // y_points
    pts = []
    x = step_x // 2
    for _ in range(x_points):
        y = step_y // 2
        for _ in range(y_points):
            if 0 <= x < w and 0 <= y < h:
                pts.append((x, y))
            y += step_y
        x += step_x
    return pts


# ---------------------------------------------------------------- grid


def test_grid_positions_hand_derived():
    # 426x640 (frobisher), 70 samples: x_points = int(sqrt(70 * 640 / 426)) = int(10.25) = 10, y_points = 7,
    # step_x = 64, step_y = 60 -> x = 32 + 64 i, y = 30 + 60 j, x-major.
    ys, xs = grid_points(426, 640, samples=70)
    assert xs.dtype == torch.long and ys.dtype == torch.long
    exp_x = [32 + 64 * i for i in range(10) for _ in range(7)]
    exp_y = [30 + 60 * j for _ in range(10) for j in range(7)]
    assert xs.tolist() == exp_x
    assert ys.tolist() == exp_y
    # 768x1024, 70 samples: x_points = int(sqrt(93.33)) = 9, y_points = 7, step_x = 113, step_y = 109
    ys, xs = grid_points(768, 1024, samples=70)
    assert sorted(set(xs.tolist())) == [56 + 113 * i for i in range(9)]
    assert sorted(set(ys.tolist())) == [54 + 109 * j for j in range(7)]
    assert len(xs) == 63


@pytest.mark.parametrize("h,w,samples", [(426, 640, 70), (512, 768, 70), (48, 64, 70), (20, 300, 40), (300, 20, 40),
                                         (10, 10, 100), (33, 17, 5)])
def test_grid_matches_opencv_loop(h, w, samples):
    ys, xs = grid_points(h, w, samples=samples)
    assert list(zip(xs.tolist(), ys.tolist())) == _opencv_grid(h, w, samples)


def test_sample_grid_flat_indices(device):
    x = torch.rand(2, 3, 3, 48, 64, device=device)
    idx = sample_grid(x, samples=70)
    assert idx.shape == (2, 63) and idx.dtype == torch.long and idx.device.type == device.type
    ys, xs = grid_points(48, 64, samples=70)
    assert torch.equal(idx[0].cpu(), ys * 64 + xs)
    assert torch.equal(idx[0], idx[1])


def test_grid_bad_samples():
    with pytest.raises(ConfigError, match="x_points"):
        grid_points(1000, 1, samples=1)  # int(sqrt(0.001)) = 0
    with pytest.raises(ConfigError, match="x_points"):
        grid_points(2, 2, samples=1000)  # 31 columns on a 2-pixel-wide image
    with pytest.raises(ConfigError, match="y_points = 10 // 20 = 0"):
        grid_points(7, 300, samples=10)  # OpenCV asserts on the same grid
    with pytest.raises(ConfigError, match="samples: expected an int >= 1"):
        grid_points(10, 10, samples=0)
    with pytest.raises(ShapeError, match=r"5-D tensor \(B, N, C, H, W\)"):
        sample_grid(torch.rand(3, 3, 8, 8))


# ---------------------------------------------------------------- random


def test_random_reproducible_and_in_range(device):
    x = torch.zeros(3, 2, 1, 20, 30, device=device)
    a = sample_random(x, samples=500, generator=torch.Generator().manual_seed(7))
    b = sample_random(x, samples=500, generator=torch.Generator().manual_seed(7))
    c = sample_random(x, samples=500, generator=torch.Generator().manual_seed(8))
    assert a.shape == (3, 500) and a.dtype == torch.long and a.device.type == device.type
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert not torch.equal(a[0], a[1])  # independent per stack
    assert int(a.min()) >= 0 and int(a.max()) < 600
    # roughly uniform: each third of the image holds about a third of 1500 draws (binomial sd ~ 18)
    counts = torch.bincount(a.flatten().cpu() // 200, minlength=3)
    assert (counts - 500).abs().max() < 100


def test_random_bad_args():
    x = torch.zeros(1, 2, 1, 4, 4)
    with pytest.raises(ConfigError, match="samples"):
        sample_random(x, samples=0)
    with pytest.raises(ConfigError, match="generator"):
        sample_random(x, samples=3, generator=123)
    with pytest.raises(ShapeError, match="at least one pixel"):
        sample_random(torch.zeros(1, 2, 1, 0, 4), samples=3)


# ---------------------------------------------------------------- gather


def test_gather_samples_layout(device, dtype):
    x = torch.rand(2, 3, 4, 5, 6, device=device, dtype=dtype)
    idx = torch.tensor([[0, 7, 29], [5, 5, 13]], device=device)
    z = gather_samples(x, idx)
    assert z.shape == (2, 3, 3, 4) and z.dtype == dtype
    for b in range(2):
        for p in range(3):
            yy, xx = divmod(int(idx[b, p]), 6)
            assert torch.equal(z[b, p], x[b, :, :, yy, xx])
    shared = gather_samples(x, idx[0])
    assert torch.equal(shared[0], z[0])


def test_gather_samples_errors():
    x = torch.rand(1, 2, 3, 4, 5)
    with pytest.raises(ShapeError, match=r"\[0, 20\)"):
        gather_samples(x, torch.tensor([[0, 20]]))
    with pytest.raises(DTypeError, match="integer"):
        gather_samples(x, torch.tensor([[0.0, 1.0]]))
    with pytest.raises(ShapeError, match=r"\(B, P\) with B = 1"):
        gather_samples(x, torch.zeros(2, 3, dtype=torch.long))


# ---------------------------------------------------------------- histogram (Grossberg & Nayar 2003)


def _histogram_samples_numpy(stack: np.ndarray, samples: int, levels: int) -> np.ndarray:
    """Reference: np.histogram per frame/channel, CDF, argmin |F - u| (first), as bins. stack (N, H, W, C)."""
    n, c = stack.shape[0], stack.shape[-1]
    out = np.zeros((samples, n, c))
    u = np.linspace(0, 1, samples)
    for k in range(n):
        for j in range(c):
            hist = np.histogram(stack[k, ..., j], levels, range=(0, 1))[0]
            cdf = np.cumsum(hist).astype(np.float64)
            cdf /= cdf.max()
            out[:, k, j] = np.abs(cdf[None, :] - u[:, None]).argmin(axis=1)
    return out


def test_histogram_reproduces_colour_hdri(data_dir, frobisher_u8):
    ref = np.load(need(data_dir / "reference" / "colour_hdri" / "sampling" / "test_samples_Grossberg2003.npy"))
    assert ref.shape == (1000, 3, 3)  # (samples, frames, channels)
    x = torch.from_numpy(frobisher_u8).permute(0, 3, 1, 2).unsqueeze(0).double() / 255.0
    z = sample_histogram(x, samples=1000, levels=256)
    assert z.shape == (1, 1000, 3, 3)
    np.testing.assert_array_equal((z[0] * 255).round().numpy(), ref)
    np.testing.assert_allclose(z[0].numpy() * 255, ref, atol=1e-9)
    z32 = sample_histogram(x.float(), samples=1000, levels=256)
    np.testing.assert_array_equal((z32[0].double() * 255).round().numpy(), ref)


@pytest.mark.parametrize("levels,samples", [(256, 300), (100, 57), (7, 20)])
def test_histogram_matches_numpy_reference(levels, samples):
    rng = np.random.default_rng(levels)
    stack = rng.beta(2.0, 3.0, size=(3, 20, 24, 2))
    stack[0, :5] = 0.0  # plateaus in the CDF
    stack[2, -3:] = 1.0
    stack[1, 0, :6, 0] = np.arange(6) / levels  # values exactly on bin edges
    x = torch.from_numpy(stack).permute(0, 3, 1, 2).unsqueeze(0)
    z = sample_histogram(x, samples=samples, levels=levels)
    ref = _histogram_samples_numpy(stack, samples, levels)
    np.testing.assert_array_equal((z[0].numpy() * (levels - 1)).round(), ref)


def test_histogram_batched_equals_per_item(device, dtype):
    g = torch.Generator().manual_seed(0)
    x = torch.rand(3, 2, 3, 16, 20, generator=g, dtype=dtype).to(device)
    before = x.clone()
    z = sample_histogram(x, samples=64, levels=32)
    assert z.shape == (3, 64, 2, 3) and z.dtype == dtype and z.device.type == device.type
    assert torch.equal(x, before)
    for b in range(3):
        assert torch.equal(z[b : b + 1], sample_histogram(x[b : b + 1], samples=64, levels=32))
    # samples follow the CDF: non-decreasing in p, and in [0, 1]
    assert bool((z.diff(dim=1) >= 0).all()) and float(z.min()) >= 0 and float(z.max()) <= 1


def test_histogram_errors():
    with pytest.raises(DTypeError, match="floating-point"):
        sample_histogram(torch.zeros(1, 2, 3, 4, 4, dtype=torch.uint8))
    with pytest.raises(ShapeError, match="5-D"):
        sample_histogram(torch.rand(2, 3, 4, 4))
    bad = torch.rand(1, 2, 3, 4, 4)
    bad[0, 1, 2, 3, 3] = float("nan")
    with pytest.raises(ValueRangeError, match="1 NaN"):
        sample_histogram(bad)
    with pytest.raises(ValueRangeError, match=r"values <= 1"):
        sample_histogram(torch.rand(1, 2, 3, 4, 4) + 1.0)
    with pytest.raises(ConfigError, match="samples"):
        sample_histogram(torch.rand(1, 2, 3, 4, 4), samples=1)
    with pytest.raises(ConfigError, match="levels"):
        sample_histogram(torch.rand(1, 2, 3, 4, 4), levels=1)


