"""Response models: gamma, polynomial (Mitsunaga & Nayar) and EMoR (Grossberg & Nayar) inverse response LUTs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchhdr.calibration.models import (
    emor_forward,
    emor_lut,
    fit_emor,
    fit_polynomial,
    gamma_lut,
    polynomial_constrain,
    polynomial_lut,
    project_monotone,
)
from torchhdr.core.errors import ConfigError, DTypeError, ShapeError, ValueRangeError
from torchhdr.io.emor import EMoRBasis, read_emor

from ..conftest import need


@pytest.fixture(scope="module")
def basis(data_dir):
    return read_emor(need(data_dir / "crf" / "emor" / "emor.txt"))


@pytest.fixture(scope="module")
def dorf_inv(data_dir):
    """DoRF inverse curves as one (1, 201, 1024) LUT batch on the z grid (invB is k / 1023 for every curve)."""
    with np.load(need(data_dir / "crf" / "dorf" / "dorf_201_curves.npz")) as d:
        assert np.abs(d["invB"] - np.linspace(0, 1, 1024)).max() < 1e-6
        return torch.from_numpy(d["invI"].astype(np.float64)).unsqueeze(0)


def _rmse(a, b):
    return ((a - b) ** 2).mean(-1).sqrt()


def _tol(dtype):
    return 1e-12 if dtype == torch.float64 else 2e-6


# ---------------------------------------------------------------- gamma


def test_gamma_lut_values(device, dtype):
    gamma = torch.tensor([[1.0, 2.2, 0.45], [3.0, 1.5, 2.0]], dtype=dtype, device=device)
    g = gamma_lut(gamma, levels=17)
    assert g.shape == (2, 3, 17) and g.dtype == dtype and g.device.type == device.type
    z = torch.linspace(0, 1, 17, dtype=torch.float64)
    expect = z.unsqueeze(0).unsqueeze(0) ** gamma.cpu().double().unsqueeze(-1)
    torch.testing.assert_close(g.cpu().double(), expect, atol=_tol(dtype) * 10, rtol=0)
    assert bool((g[..., 0] == 0).all()) and bool((g[..., -1] == 1).all())
    assert bool((g.diff(dim=-1) > 0).all())


def test_gamma_lut_bad_input():
    with pytest.raises(ValueRangeError, match="gamma: expected values > 0"):
        gamma_lut(torch.tensor([[2.2, 0.0]]))
    with pytest.raises(ValueRangeError, match="gamma: expected finite"):
        gamma_lut(torch.tensor([[float("nan")]]))
    with pytest.raises(ShapeError, match=r"gamma: expected a 2-D tensor \(B, C\)"):
        gamma_lut(torch.tensor([2.2]))
    with pytest.raises(DTypeError, match="gamma: expected a floating-point"):
        gamma_lut(torch.tensor([[2]]))
    with pytest.raises(ConfigError, match="levels: expected an int >= 2"):
        gamma_lut(torch.tensor([[2.2]]), levels=1)


# ---------------------------------------------------------------- polynomial


def test_polynomial_constrain_exact(device, dtype, generator):
    c = torch.randn(3, 2, 5, generator=generator).to(device=device, dtype=dtype)
    before = c.clone()
    k = polynomial_constrain(c)
    assert torch.equal(c, before)  # not in place
    assert bool((k[..., 0] == 0).all()) and torch.equal(k[..., 1:-1], c[..., 1:-1])
    torch.testing.assert_close(k.sum(-1), torch.ones(3, 2, dtype=dtype, device=device), atol=_tol(dtype) * 10, rtol=0)
    g = polynomial_lut(k, levels=64)
    assert bool((g[..., 0] == 0).all()) and bool((g[..., -1] == 1).all())
    # constrained coefficients are their own normalisation: g is the raw polynomial
    z = torch.linspace(0, 1, 64, dtype=torch.float64)
    raw = torch.stack([torch.from_numpy(np.polynomial.polynomial.polyval(z.numpy(), row)) for row in
                       k.reshape(-1, 5).cpu().double().numpy()]).reshape(3, 2, 64)
    torch.testing.assert_close(g.cpu().double(), raw, atol=1e-5 if dtype == torch.float32 else 1e-12, rtol=0)


def test_polynomial_lut_normalises(dtype):
    c = torch.tensor([[[0.3, 1.0, 2.0, 1.0]]], dtype=dtype)  # p(0) = 0.3, p(1) = 4.3
    z = torch.linspace(0, 1, 11, dtype=dtype)
    expect = (z + 2 * z**2 + z**3) / 4.0
    torch.testing.assert_close(polynomial_lut(c, levels=11)[0, 0], expect, atol=_tol(dtype) * 10, rtol=0)


def test_polynomial_lut_monotone_projection():
    c = torch.tensor([[[0.0, 3.0, -9.0, 7.0]]], dtype=torch.float64)  # p'(z) = 3 - 18 z + 21 z^2 < 0 inside
    raw = polynomial_lut(c, levels=101)
    assert bool((raw.diff(dim=-1) < 0).any())
    mono = polynomial_lut(c, levels=101, monotone=True)
    assert bool((mono.diff(dim=-1) >= -1e-15).all())
    torch.testing.assert_close(mono, project_monotone(raw))
    # an already monotone LUT is unchanged
    g = gamma_lut(torch.tensor([[2.2]], dtype=torch.float64))
    torch.testing.assert_close(project_monotone(g), g, atol=1e-14, rtol=0)


def test_polynomial_bad_input():
    with pytest.raises(ShapeError, match=r"coeffs: expected a 3-D tensor"):
        polynomial_lut(torch.zeros(2, 3))
    with pytest.raises(ShapeError, match=r"K \+ 1 >= 2 coefficients"):
        polynomial_lut(torch.zeros(1, 1, 1))
    with pytest.raises(ValueRangeError, match=r"p\(1\) != p\(0\)"):
        polynomial_lut(torch.tensor([[[0.5, 1.0, -1.0]]]))
    with pytest.raises(ValueRangeError, match="coeffs: expected finite"):
        polynomial_constrain(torch.tensor([[[0.0, float("inf"), 1.0]]]))
    with pytest.raises(ConfigError, match="order: expected an int >= 1"):
        fit_polynomial(torch.rand(1, 1, 16), order=0)
    with pytest.raises(ValueRangeError, match=r"g\(1\) > g\(0\)"):
        fit_polynomial(torch.ones(1, 1, 16))
    with pytest.raises(ValueRangeError, match="lut: expected finite"):
        fit_polynomial(torch.full((1, 1, 16), float("nan")))


def test_fit_polynomial_recovers_known(device, dtype, generator):
    free = 0.3 * torch.randn(2, 3, 5, generator=generator, dtype=torch.float64)
    truth = polynomial_constrain(torch.cat([torch.zeros(2, 3, 1, dtype=torch.float64), free,
                                            torch.zeros(2, 3, 1, dtype=torch.float64)], -1))  # order 6
    lut = polynomial_lut(truth, levels=256).to(device=device, dtype=dtype)
    scaled = 3.0 * lut + 0.25  # the fit normalises g(0) = 0, g(1) = 1 first
    before = scaled.clone()
    c = fit_polynomial(scaled, order=6)
    assert torch.equal(scaled, before)
    assert c.shape == (2, 3, 7) and c.dtype == dtype and c.device.type == device.type
    atol = 1e-8 if dtype == torch.float64 else 5e-3  # float32 LUT rounding is amplified by the ill-conditioned z^k
    torch.testing.assert_close(c.cpu().double(), truth, atol=atol, rtol=0)
    torch.testing.assert_close(polynomial_lut(c, levels=256), lut, atol=1e-10 if dtype == torch.float64 else 1e-5, rtol=0)
    # batched == per item
    one = fit_polynomial(scaled[1:2, 2:3], order=6)
    torch.testing.assert_close(one, c[1:2, 2:3], atol=1e-10 if dtype == torch.float64 else 1e-4, rtol=0)


def test_fit_polynomial_order_one_is_linear():
    c = fit_polynomial(gamma_lut(torch.tensor([[2.2]])), order=1)
    assert c.tolist() == [[[0.0, 1.0]]]


def test_fit_polynomial_dorf(dorf_inv):
    c = fit_polynomial(dorf_inv, order=6)
    r = _rmse(polynomial_lut(c, levels=1024), dorf_inv)[0]  # (201,)
    # measured: mean 0.0051, median 0.0015, max 0.048 over the 201 DoRF curves
    assert float(r.mean()) < 0.006 and float(r.median()) < 0.002 and float(r.max()) < 0.05
    # higher order fits better (nested least squares)
    r3 = _rmse(polynomial_lut(fit_polynomial(dorf_inv, order=3), levels=1024), dorf_inv)[0]
    assert float(r3.mean()) > 2 * float(r.mean())


# ---------------------------------------------------------------- EMoR


def test_emor_zero_coeffs_is_inverse_of_f0(basis, device, dtype):
    b = basis.to(device)
    for m in (0, 5):
        g = emor_lut(torch.zeros(2, 3, m, dtype=dtype, device=device), b, levels=256)
        assert g.shape == (2, 3, 256) and g.dtype == dtype
        z = np.linspace(0, 1, 256)
        expect = np.interp(z, basis.f0.numpy(), basis.E.numpy())
        np.testing.assert_allclose(g[1, 2].cpu().double().numpy(), expect, atol=1e-12 if dtype == torch.float64 else 1e-6)
        assert float(g[..., 0].abs().max()) == 0.0 and bool((g[..., -1] == 1).all())


def test_emor_forward_and_monotone_output(basis, generator):
    c = 0.5 * torch.randn(4, 3, 8, generator=generator, dtype=torch.float64)
    c[0, 0, 0] = 6.0  # a forward curve far outside the monotone set
    f = emor_forward(c, basis)
    torch.testing.assert_close(f, basis.f0 + torch.einsum("bcm,mk->bck", c, basis.h[:8]))
    assert bool((f[0, 0].diff() < 0).any())
    g = emor_lut(c, basis, levels=128)
    assert bool((g.diff(dim=-1) >= 0).all())
    assert float(g[..., 0].abs().max()) < 1e-12 and float((g[..., -1] - 1).abs().max()) < 1e-12
    # batched == per item
    torch.testing.assert_close(emor_lut(c[2:3, 1:2], basis, levels=128), g[2:3, 1:2])


def test_fit_emor_roundtrip(basis, generator):
    truth = torch.tensor([[[0.5, -0.3, 0.2]], [[-0.8, 0.1, 0.05]]], dtype=torch.float64)  # monotone forward curves
    assert bool((emor_forward(truth, basis).diff(dim=-1) >= 0).all())
    lut = emor_lut(truth, basis, levels=1024)
    c = fit_emor(2.0 * lut, basis, M=3)
    assert c.shape == (2, 1, 3)
    torch.testing.assert_close(c, truth, atol=1e-4, rtol=0)  # limited by the piecewise-linear inversions


def test_fit_emor_dorf(basis, dorf_inv):
    rmse = {}
    for m in (3, 5, 10, 25):
        g = emor_lut(fit_emor(dorf_inv, basis, M=m), basis, levels=1024)
        rmse[m] = _rmse(g, dorf_inv)[0]
    # measured mean RMSE over 201 curves: M=3 0.0063, M=5 0.0027, M=10 0.00081, M=25 0.00032
    assert float(rmse[5].mean()) < 0.0035 and float(rmse[5].max()) < 0.02
    assert float(rmse[10].mean()) < 0.001 and float(rmse[25].mean()) < 0.0005
    assert float(rmse[3].mean()) > float(rmse[5].mean()) > float(rmse[10].mean()) > float(rmse[25].mean())
    # EMoR with 5 coefficients beats a degree-6 polynomial (6 free numbers minus one constraint) on DoRF
    poly = _rmse(polynomial_lut(fit_polynomial(dorf_inv, order=6), levels=1024), dorf_inv)[0]
    assert float(rmse[5].mean()) < float(poly.mean())


def test_emor_bad_input(basis):
    with pytest.raises(ShapeError, match=r"M <= 25"):
        emor_lut(torch.zeros(1, 1, 26, dtype=torch.float64), basis)
    with pytest.raises(ShapeError, match=r"coeffs: expected a 3-D tensor \(B, C, M\)"):
        emor_lut(torch.zeros(1, 5, dtype=torch.float64), basis)
    with pytest.raises(ShapeError, match="basis: expected E"):
        emor_lut(torch.zeros(1, 1, 2), EMoRBasis(basis.E, basis.f0, basis.h[:, :10]))
    with pytest.raises(ShapeError, match="basis: expected an EMoRBasis"):
        emor_lut(torch.zeros(1, 1, 2), "emor.txt")
    with pytest.raises(ConfigError, match="M: expected an int <= 25"):
        fit_emor(gamma_lut(torch.tensor([[2.2]])), basis, M=26)
    with pytest.raises(ConfigError, match="levels"):
        emor_lut(torch.zeros(1, 1, 2), basis, levels=1)


# ---------------------------------------------------------------- gradients


def test_gradcheck_gamma():
    gamma = torch.tensor([[2.2, 0.7]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: gamma_lut(x, levels=9), (gamma,))


def test_gradcheck_polynomial(generator):
    c = torch.tensor([[[0.1, 1.0, 0.5, -0.2]], [[0.0, 0.3, 0.9, 0.4]]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: polynomial_lut(x, levels=9), (c,))
    assert torch.autograd.gradcheck(lambda x: polynomial_lut(polynomial_constrain(x), levels=9), (c,))


def test_gradcheck_emor(basis):
    c = torch.tensor([[[0.31, -0.17, 0.11]]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: emor_lut(x, basis, levels=13), (c,))
