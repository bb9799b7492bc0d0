"""Tests of torchhdr.calibration.rank (Lee et al. 2013 rank minimisation and the shared rank solver)."""

from __future__ import annotations

import inspect
import math

import pytest
import torch

from torchhdr.calibration.rank import (
    CalibrateLee,
    calibrate_lee,
    rank_polynomial,
    rank_polynomial_slope,
    reject_outliers,
    resolve_ambiguity,
    second_condition_number,
    solve_rank,
)
from torchhdr.core.errors import (
    ConfigError,
    DTypeError,
    ExposureError,
    ShapeError,
    ValueRangeError,
)
from torchhdr.metrics import inverse_crf_rmse
from torchhdr.pipeline import build_op, get_op
from torchhdr.testing import response_dorf, synthetic_stack

from ..conftest import need

EXPOSURES = (0.0625, 0.125, 0.25, 0.5, 1.0)


def loguniform_stacks(curves, noise: float, *, size: int = 64, seed: int = 0, dtype=torch.float32):
    """Seed 001's static protocol: log2 E uniform in [-7, 1], 5 exposures a stop apart, curve, noise, 8 bit."""
    g = torch.Generator().manual_seed(seed)
    e = torch.exp2(-7.0 + 8.0 * torch.rand(len(curves), 1, 1, size, size, generator=g, dtype=torch.float64))
    t = torch.tensor(EXPOSURES, dtype=torch.float64).view(1, -1, 1, 1, 1)
    x = (e * t).clamp(0.0, 1.0)
    z = torch.stack([curves[b](x[b]) for b in range(len(curves))])
    if noise > 0:
        z = z + noise * torch.randn(z.shape, generator=g, dtype=torch.float64)
    z = (z * 255.0).round().clamp(0.0, 255.0) / 255.0
    truth = torch.stack([cv.inverse_lut(256) for cv in curves]).reshape(len(curves), 1, 256).double()
    return z.to(dtype), torch.tensor(EXPOSURES, dtype=dtype).expand(len(curves), 5), truth


@pytest.fixture(scope="module")
def dorf_curves(data_dir):
    path = need(data_dir / "crf" / "dorf" / "dorf_201_curves.npz")
    return [response_dorf(str(path), i) for i in range(0, 201, 25)]  # 9 real curves


# ---------------------------------------------------------------------------------------------------------------
# building blocks


def test_polynomial_constraints_and_slope(dtype):
    c = torch.randn(4, 5, generator=torch.Generator().manual_seed(0), dtype=dtype)
    z = torch.linspace(0, 1, 101, dtype=dtype).expand(4, 101)
    g = rank_polynomial(c, z)
    torch.testing.assert_close(g[:, 0], torch.zeros(4, dtype=dtype))
    torch.testing.assert_close(g[:, -1], torch.ones(4, dtype=dtype))
    zz = z.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(rank_polynomial(c, zz).sum(), zz)
    torch.testing.assert_close(rank_polynomial_slope(c, z), grad)


def test_second_condition_number():
    base = torch.rand(50, 1, dtype=torch.float64) + 0.1
    rank_one = base * torch.tensor([[1.0, 2.0, 4.0]], dtype=torch.float64)
    assert float(second_condition_number(rank_one)) < 1e-7
    noisy = rank_one + 0.05 * torch.randn(50, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    k = float(second_condition_number(noisy))
    assert 1e-3 < k < 1.0
    # row weights: a zero-weight outlier row does not count
    bad = torch.cat([rank_one, torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)])
    w = torch.ones(51, dtype=torch.float64)
    assert float(second_condition_number(bad, w)) > 1e-3
    w[-1] = 0
    assert float(second_condition_number(bad, w)) < 1e-7
    assert float(second_condition_number(torch.zeros(5, 2, dtype=torch.float64))) == 0.0


def test_solve_rank_recovers_power_curve_shape():
    """Observation matrix built with the exact inverse g(z) = z^2 (representable): the solver finds a rank-one g."""
    true_c = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)  # z + z(z-1) z = z^2
    z = torch.linspace(0.05, 0.95, 40, dtype=torch.float64)
    e = z.square()  # irradiance of the points in the short frame
    long = (2.0 * e).clamp(max=1).sqrt()
    keep = 2.0 * e < 1
    obs = torch.stack([z[keep], long[keep]], -1).reshape(1, 1, -1, 2)
    w = torch.ones(obs.shape[:3], dtype=torch.float64)
    c = solve_rank(obs, w, degree=4, iterations=100)
    g = rank_polynomial(c, obs.reshape(1, -1)).reshape(obs.shape)
    assert float(second_condition_number(g, w)) < 1e-3
    # the rank objective does not pin the exponent; with the known ratio 2 it is resolved
    gam = resolve_ambiguity(c, obs[..., 0].flatten(1), obs[..., 1].flatten(1),
                            torch.full((1, obs.shape[2]), math.log(2.0), dtype=torch.float64), w.flatten(1))
    zz = torch.linspace(0, 1, 101, dtype=torch.float64)
    est = rank_polynomial(c, zz.reshape(1, -1)).clamp(0, 1) ** gam.reshape(1, 1)
    truth = rank_polynomial(true_c, zz.reshape(1, -1))
    assert float((est - truth).abs().max()) < 0.01


def test_resolve_ambiguity_exact_gamma():
    # g_hat = z^(1/2) while the truth is z (gamma = 2): pairs with ratio 3
    lo = torch.linspace(0.01, 0.3, 30, dtype=torch.float64).reshape(1, -1)
    hi = 3 * lo
    c = torch.zeros(1, 5, dtype=torch.float64)  # g_hat(z) = z
    gam = resolve_ambiguity(c, lo.sqrt(), hi.sqrt(), torch.full_like(lo, math.log(3.0)), torch.ones_like(lo))
    assert abs(float(gam) - 2.0) < 1e-6


def test_reject_outliers_drops_bad_rows():
    z = torch.linspace(0.05, 0.45, 60, dtype=torch.float64)
    obs = torch.stack([z, 2 * z], -1)
    obs[::10, 1] = 0.02  # 6 rows from a moving object (dark in the long frame)
    obs = obs.reshape(1, 1, 60, 2)
    w = torch.ones(1, 1, 60, dtype=torch.float64)
    kept = reject_outliers(obs, w, torch.zeros(1, 5, dtype=torch.float64))
    assert bool((kept[0, 0, ::10] == 0).all())
    assert int(kept.sum()) >= 50


# ---------------------------------------------------------------------------------------------------------------
# calibrate_lee


def test_lee_recovers_dorf_curves_static_protocol(dorf_curves):
    """Issue 3 target (static protocol): median inverse-CRF RMSE <= 0.01 at every noise level."""
    for noise in (0.0, 0.01):
        x, t, truth = loguniform_stacks(dorf_curves, noise)
        lut = calibrate_lee(x, t)
        err = inverse_crf_rmse(lut.double(), truth)
        # measured (9 curves, 64x64): median 0.0030 / 0.0047 at noise 0 / 0.01
        assert float(err.median()) <= 0.01, (noise, err)
        assert bool((lut.diff(dim=-1) >= 0).all())


def test_lee_single_matrix_mode(dorf_curves):
    x, t, truth = loguniform_stacks(dorf_curves, 0.0)
    err = inverse_crf_rmse(calibrate_lee(x, t, group_size=None).double(), truth)
    assert float(err.median()) <= 0.03, err  # measured 0.012: one 5-column matrix keeps few pixels


@pytest.mark.parametrize("response", ["gamma", "sigmoid"])
def test_lee_synthetic_scene(response, device, dtype):
    s = synthetic_stack(generator=3, response=response, frames=4, stops=1.0, height=48, width=64, channels=3,
                        dtype=dtype, device=device)
    lut = calibrate_lee(s.images, s.exposure)
    assert lut.shape == (1, 3, 256) and lut.dtype == dtype and lut.device == s.images.device
    err = float(inverse_crf_rmse(lut, s.inverse_response))
    assert err < 0.02, err
    torch.testing.assert_close(lut[..., 128], torch.ones_like(lut[..., 128]))


def test_lee_batched_equals_single_and_frame_order():
    s = synthetic_stack(batch=2, generator=5, frames=3, stops=1.0, height=32, width=48, channels=1,
                        dtype=torch.float64)
    both = calibrate_lee(s.images, s.exposure, iterations=20)
    for b in range(2):
        one = calibrate_lee(s.images[b : b + 1], s.exposure[b : b + 1], iterations=20)
        torch.testing.assert_close(both[b : b + 1], one, atol=1e-9, rtol=1e-7)
    perm = torch.tensor([2, 0, 1])
    shuffled = calibrate_lee(s.images[:, perm], s.exposure[:, perm], iterations=20)
    torch.testing.assert_close(shuffled, both, atol=1e-9, rtol=1e-7)


def test_lee_module_matches_function_and_registry():
    s = synthetic_stack(generator=1, frames=3, stops=1.0, height=32, width=48, channels=1, dtype=torch.float64)
    op = CalibrateLee(iterations=10, samples=300)
    torch.testing.assert_close(op(s.images, s.exposure), calibrate_lee(s.images, s.exposure, iterations=10,
                                                                         samples=300))
    kw = {k for k, p in inspect.signature(calibrate_lee).parameters.items() if p.kind == p.KEYWORD_ONLY}
    assert kw == set(op.get_config())
    assert get_op("calibration.lee").cls is CalibrateLee
    assert isinstance(build_op("calibration.lee", {"degree": 5}), CalibrateLee)


def test_lee_bad_inputs():
    s = synthetic_stack(generator=1, frames=3, stops=1.0, height=40, width=40, channels=1)
    with pytest.raises(ShapeError):
        calibrate_lee(s.images[:, :1], s.exposure[:, :1])
    with pytest.raises(ExposureError):
        calibrate_lee(s.images, torch.tensor([[1.0, 1.0, 1.0]]))
    with pytest.raises(ExposureError):
        calibrate_lee(s.images, torch.tensor([[1.0, -1.0, 2.0]]))
    with pytest.raises(DTypeError):
        calibrate_lee((s.images * 255).to(torch.int16), s.exposure)
    with pytest.raises(ValueRangeError):
        calibrate_lee(torch.ones_like(s.images), s.exposure)  # all saturated: no valid rows
    for bad in ({"degree": 1}, {"group_size": 1}, {"low": 0.9, "high": 0.1}, {"iterations": 0},
                {"monotonicity": -1.0}, {"low": float("nan")}):
        with pytest.raises(ConfigError):
            CalibrateLee(**bad)
    x = s.images.clone()
    calibrate_lee(s.images, s.exposure, samples=256, min_rows=10, iterations=5)
    assert torch.equal(x, s.images)  # input untouched
