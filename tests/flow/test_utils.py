"""torchhdr.flow helpers: forward-backward consistency, colour wheel, end-point error."""

from __future__ import annotations

import pytest
import torch

from torchhdr.core.errors import ConfigError, DTypeError, ShapeError
from torchhdr.flow import (
    color_wheel,
    endpoint_error,
    flow_epe,
    flow_to_color,
    forward_backward_consistency,
)


def const(dx: float, dy: float, h: int = 6, w: int = 8, dtype=torch.float32, device="cpu") -> torch.Tensor:
    f = torch.zeros(1, 2, h, w, dtype=dtype, device=device)
    f[:, 0], f[:, 1] = dx, dy
    return f


def test_consistency_of_a_translation(device, dtype):
    fw, bw = const(2.0, -1.0, dtype=dtype, device=device), const(-2.0, 1.0, dtype=dtype, device=device)
    m = forward_backward_consistency(fw, bw)
    assert m.shape == (1, 1, 6, 8) and m.dtype == torch.bool
    # consistent wherever p + fw(p) lies in the frame (x + 2 <= 7, y - 1 >= 0)
    expect = torch.zeros(1, 1, 6, 8, dtype=torch.bool)
    expect[..., 1:, :6] = True
    assert torch.equal(m.cpu(), expect)


def test_inconsistent_flow_is_flagged(dtype):
    fw = const(1.0, 0.0, h=10, w=10, dtype=dtype)
    bw = const(-1.0, 0.0, h=10, w=10, dtype=dtype)
    bw[..., 4:7, 4:7] = 3.0  # an occluder-like region where the backward flow disagrees
    m = forward_backward_consistency(fw, bw)
    # pixels p with p + (1, 0) inside the bad square fail, others pass
    assert not bool(m[0, 0, 5, 4]) and bool(m[0, 0, 1, 1])
    # alpha2 governs the absolute tolerance
    assert bool(forward_backward_consistency(fw, bw, alpha2=100.0)[0, 0, 5, 4])


def test_consistency_bad_inputs():
    with pytest.raises(ShapeError, match="one shape"):
        forward_backward_consistency(const(0, 0), const(0, 0, h=5))
    with pytest.raises(ShapeError, match=r"\(B, 2, H, W\)"):
        forward_backward_consistency(torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 4))
    with pytest.raises(ConfigError, match="alpha1"):
        forward_backward_consistency(const(0, 0), const(0, 0), alpha1=-1.0)


def test_color_wheel():
    w = color_wheel(dtype=torch.float64)
    assert w.shape == (55, 3) and float(w.min()) >= 0 and float(w.max()) <= 1
    assert w[0].tolist() == [1.0, 0.0, 0.0] and w[15].tolist() == [1.0, 1.0, 0.0] and w[21].tolist() == [0.0, 1.0, 0.0]


def test_flow_to_color_directions(dtype):
    f = torch.zeros(1, 2, 1, 5, dtype=dtype)
    f[0, 0, 0, 1] = 1.0   # +x: red (start / end of the wheel)
    f[0, 0, 0, 2] = -1.0  # -x: middle of the wheel (cyan-blue)
    f[0, 1, 0, 3] = 1.0   # +y
    f[0, 0, 0, 4] = 0.5   # half magnitude: desaturated towards white
    rgb = flow_to_color(f)
    assert rgb.shape == (1, 3, 1, 5) and rgb.dtype == dtype
    assert rgb[0, :, 0, 0].tolist() == [1.0, 1.0, 1.0]  # zero flow is white
    r, g, b = rgb[0, :, 0, 1].tolist()
    assert r > 0.9 and g < 0.2 and b < 0.2  # red
    r, g, b = rgb[0, :, 0, 2].tolist()
    assert r < 0.1 and b > 0.9  # cyan-blue
    assert float(rgb[0, :, 0, 4].min()) > 0.4  # half saturation
    assert not torch.allclose(rgb[0, :, 0, 3], rgb[0, :, 0, 1])
    # explicit max_flow: beyond it the colour is dimmed
    dim = flow_to_color(f * 4, max_flow=1.0)
    assert float(dim[0, :, 0, 1].max()) <= 0.75 + 1e-6
    # per-image normalisation in a batch
    both = flow_to_color(torch.cat([f, f * 10]))
    assert torch.allclose(both[0], both[1], atol=1e-6)


def test_flow_to_color_bad_inputs():
    with pytest.raises(ShapeError):
        flow_to_color(torch.zeros(1, 3, 2, 2))
    with pytest.raises(DTypeError):
        flow_to_color(torch.zeros(1, 2, 2, 2, dtype=torch.long))
    with pytest.raises(ConfigError, match="max_flow"):
        flow_to_color(torch.zeros(1, 2, 2, 2), max_flow=0.0)


def test_endpoint_error_matches_metric(device, dtype):
    g = torch.Generator().manual_seed(0)
    a = torch.randn(2, 2, 5, 7, generator=g).to(device, dtype)
    b = torch.randn(2, 2, 5, 7, generator=g).to(device, dtype)
    e = endpoint_error(a, b)
    assert e.shape == (2, 1, 5, 7)
    assert torch.allclose(e.flatten(1).mean(1), flow_epe(a, b), atol=1e-5)
    with pytest.raises(ShapeError):
        endpoint_error(a, b[:, :, :4])
