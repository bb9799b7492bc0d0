"""Tests of torchhdr.calibration.response: apply / invert LUTs, gradients, exact 8-bit levels, broadcasting."""

from __future__ import annotations

import pytest
import torch

from torchhdr.calibration.response import ResponseLUT, apply_response, identity_response, invert_response
from torchhdr.core.errors import DTypeError, ShapeError


def _gamma_lut(levels=256, dtype=torch.float64, device="cpu", batch=None):
    z = torch.linspace(0, 1, levels, dtype=dtype, device=device)
    lut = torch.stack([z.pow(2.2), z.pow(1.8), (torch.exp(3 * z) - 1) / (torch.exp(torch.tensor(3.0)) - 1).to(dtype)])
    return lut if batch is None else lut.unsqueeze(0).expand(batch, -1, -1).clone()


def test_8bit_levels_hit_lut_entries(device, dtype):
    lut = torch.rand(2, 3, 256, dtype=dtype, device=device).cumsum(-1)
    k = torch.arange(256, device=device)
    z = (k.to(dtype) / 255).reshape(1, 1, 1, 16, 16).expand(2, 1, 3, 16, 16)
    out = apply_response(lut, z)
    expect = lut[:, :, k].reshape(2, 3, 16, 16).unsqueeze(1)
    assert torch.equal(out, expect)  # k / 255 * 255 == k in float32 and float64: no interpolation at all


def test_linear_interpolation_between_levels(dtype):
    lut = torch.tensor([[0.0, 1.0, 4.0, 9.0]], dtype=dtype)  # (C, L) with L = 4 levels at 0, 1/3, 2/3, 1
    z = torch.tensor([0.0, 1 / 6, 0.5, 5 / 6, 1.0], dtype=dtype).reshape(1, 1, 1, 5)
    torch.testing.assert_close(apply_response(lut, z)[0, 0, 0], torch.tensor([0.0, 0.5, 2.5, 6.5, 9.0], dtype=dtype))
    # values outside [0, 1] clamp to the end levels
    out = apply_response(lut, torch.tensor([-0.5, 1.5], dtype=dtype).reshape(1, 1, 1, 2))
    assert out.flatten().tolist() == [0.0, 9.0]


def test_apply_invert_round_trip(device, dtype):
    lut = _gamma_lut(dtype=dtype, device=device, batch=2)
    g = torch.Generator().manual_seed(0)
    z = torch.rand(2, 4, 3, 8, 8, generator=g, dtype=dtype).to(device)
    back = invert_response(lut, apply_response(lut, z))
    tol = 1e-9 if dtype == torch.float64 else 2e-4
    torch.testing.assert_close(back, z, atol=tol, rtol=0)
    x = torch.rand(2, 3, 8, 8, generator=g, dtype=dtype).to(device)
    torch.testing.assert_close(apply_response(lut, invert_response(lut, x)), x, atol=tol, rtol=0)
    # beyond the LUT's range: clip to 0 / 1
    ends = invert_response(lut, torch.tensor([-1.0, 5.0], dtype=dtype, device=device).reshape(1, 1, 1, 2).expand(2, 3, 1, 2))
    assert ends[..., 0].eq(0).all() and ends[..., 1].eq(1).all()


def test_gradcheck_apply_response():
    lut = _gamma_lut(levels=9).unsqueeze(0).requires_grad_(True)
    g = torch.Generator().manual_seed(1)
    # keep values away from the LUT knots (the map is piecewise linear there)
    z = ((torch.randint(0, 8, (1, 2, 3, 3, 3), generator=g).double() + 0.2 + 0.6 * torch.rand(1, 2, 3, 3, 3, generator=g,
                                                                                        dtype=torch.float64)) / 8)
    z.requires_grad_(True)
    assert torch.autograd.gradcheck(apply_response, (lut, z), eps=1e-6, atol=1e-6)


def test_invert_non_monotone_lut_is_defined(dtype):
    lut = torch.tensor([[0.0, 0.5, 0.3, 0.6, 0.6, 1.0]], dtype=dtype)  # dips, then a plateau
    x = torch.linspace(-0.2, 1.2, 57, dtype=dtype).reshape(1, 1, 1, 57)
    z = invert_response(lut, x)
    assert torch.isfinite(z).all() and float(z.min()) >= 0 and float(z.max()) <= 1
    assert bool((z.diff(dim=-1) >= 0).all())  # still a monotone map
    # it inverts the monotone envelope (cummax) of the LUT
    env = torch.cummax(lut, dim=-1).values
    mid = torch.tensor([0.25, 0.8], dtype=dtype).reshape(1, 1, 1, 2)
    torch.testing.assert_close(apply_response(env, invert_response(lut, mid)), mid)


def test_broadcast_and_shapes(device):
    lut = _gamma_lut(device=device, dtype=torch.float32)  # (C, L)
    z = torch.rand(3, 2, 3, 4, 4, device=device)
    a = apply_response(lut, z)
    b = apply_response(lut.unsqueeze(0).expand(3, -1, -1), z)
    torch.testing.assert_close(a, b)
    grey = apply_response(lut[:1].unsqueeze(0), z)  # (1, 1, L) shared by all channels
    torch.testing.assert_close(grey[:, :, 1], apply_response(lut[:1].unsqueeze(0), z[:, :, 1:2])[:, :, 0])
    assert apply_response(lut, z[:, 0]).shape == (3, 3, 4, 4)
    with pytest.raises(ShapeError, match=r"\(B, C, L\)"):
        apply_response(lut[:2], z)
    with pytest.raises(ShapeError, match=r"\(B, C, L\) or \(C, L\)"):
        apply_response(lut.reshape(-1), z)
    with pytest.raises(ShapeError, match=r"\(B, N, C, H, W\) or \(B, C, H, W\)"):
        apply_response(lut, z[0, 0, 0])
    with pytest.raises(DTypeError, match="floating-point"):
        apply_response(lut.long(), z)


def test_batched_equals_per_item_and_inputs_unchanged(dtype):
    lut = _gamma_lut(dtype=dtype, batch=2)
    lut[1] = lut[1].pow(1.3)
    z = torch.rand(2, 3, 3, 5, 5, dtype=dtype)
    lut0, z0 = lut.clone(), z.clone()
    out = apply_response(lut, z)
    inv = invert_response(lut, out)
    for b in range(2):
        torch.testing.assert_close(out[b : b + 1], apply_response(lut[b : b + 1], z[b : b + 1]))
        torch.testing.assert_close(inv[b : b + 1], invert_response(lut[b : b + 1], out[b : b + 1]))
    assert torch.equal(lut, lut0) and torch.equal(z, z0)


def test_identity_and_wrapper():
    ident = identity_response(3, 256)
    assert ident.shape == (1, 3, 256)
    z = torch.rand(1, 3, 6, 6)
    torch.testing.assert_close(apply_response(ident, z), z)
    lut = ResponseLUT(_gamma_lut(dtype=torch.float32))
    assert lut.levels == 256 and lut.lut.shape == (1, 3, 256)
    norm = lut.normalized(0.5)
    mid = apply_response(norm.lut, torch.full((1, 3, 1, 1), 0.5))
    torch.testing.assert_close(mid, torch.ones_like(mid))
    torch.testing.assert_close(lut.inverse(lut.apply(z)), z, atol=2e-4, rtol=0)
    assert torch.isfinite(lut.log()).all()
