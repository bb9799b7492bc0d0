"""Tests of torchhdr.calibration.mitsunaga_nayar against synthetic ground truth (known response and exposures)."""

from __future__ import annotations

import inspect

import pytest
import torch

from torchhdr.calibration.mitsunaga_nayar import (
    CalibrateMitsunagaNayar,
    calibrate_mitsunaga_nayar,
    solve_mitsunaga_nayar,
)
from torchhdr.calibration.sampling import gather_samples, sample_grid
from torchhdr.core.errors import (
    ConfigError,
    DTypeError,
    ExposureError,
    ShapeError,
    ValueRangeError,
)
from torchhdr.metrics import inverse_crf_rmse
from torchhdr.pipeline import build_op, get_op
from torchhdr.testing import synthetic_stack
from torchhdr.testing.responses import response_polynomial

#: a DoRF-like (concave, film-like) polynomial forward response, monotone on [0, 1]
DORF_LIKE = [0.0, 2.2, -1.9, 0.7]


def _stack(response="gamma", seed=0, dtype=torch.float64, device="cpu", **kw):
    if response == "dorf":
        response = response_polynomial(DORF_LIKE)
    s = synthetic_stack(generator=seed, response=response, frames=4, height=48, width=64, dtype=dtype,
                        device=device, **kw)
    return s.images, s.exposure, s.inverse_response


@pytest.mark.parametrize("response", ["gamma", "dorf"])
def test_recovers_known_response(response, device, dtype):
    x, t, truth = _stack(response, dtype=dtype, device=device)
    lut = calibrate_mitsunaga_nayar(x, t)
    assert lut.shape == truth.shape and lut.dtype == dtype and lut.device == x.device
    err = float(inverse_crf_rmse(lut, truth))
    # measured (cpu, f32 and f64): gamma 0.0014, dorf 0.0127 (order 3, refined ratios)
    assert err <= 0.02, err
    err_fixed = float(inverse_crf_rmse(calibrate_mitsunaga_nayar(x, t, refine_ratios=False, order=4), truth))
    assert err_fixed <= 0.01, err_fixed  # measured: gamma 0.0010, dorf 0.0017


def test_output_monotone_and_normalised(device):
    x, t, _ = _stack("dorf", device=device)
    for order in (1, 2, 3, 5):
        lut = calibrate_mitsunaga_nayar(x, t, order=order, levels=64)
        assert bool((lut.diff(dim=-1) >= 0).all())
        assert torch.allclose(lut[..., 0], torch.zeros_like(lut[..., 0]))
        torch.testing.assert_close(lut[..., 32], torch.ones_like(lut[..., 32]))  # g(z_mid) = 1, z_mid = L // 2


def test_wrong_exposures_are_refined():
    x, t, truth = _stack("dorf")
    r_true = t[:, :-1] / t[:, 1:]
    wrong = t * torch.tensor([[1.0, 1.3, 1.0, 1.0]], dtype=t.dtype)  # frame 1 30% off: ratios -23%, +30%, 0%
    r0 = wrong[:, :-1] / wrong[:, 1:]
    z = gather_samples(x, sample_grid(x, samples=1000))
    err0 = float((r0 / r_true - 1).abs().max())
    _, r = solve_mitsunaga_nayar(z, r0, order=4)
    err = float((r / r_true - 1).abs().max())
    # measured: 0.30 -> 0.043 (lstsq update), 0.30 -> 0.004 (paper's mean update)
    assert err0 > 0.29 and err < 0.1, (err0, err)
    _, r_mean = solve_mitsunaga_nayar(z, r0, order=4, ratio_update="mean")
    assert float((r_mean / r_true - 1).abs().max()) < 0.1
    good = float(inverse_crf_rmse(calibrate_mitsunaga_nayar(x, wrong, order=4, refine_ratios=True), truth))
    fixed = float(inverse_crf_rmse(calibrate_mitsunaga_nayar(x, wrong, order=4, refine_ratios=False), truth))
    # measured: refined 0.0065, fixed wrong ratios 0.0298
    assert good <= 0.02 and good < 0.5 * fixed, (good, fixed)


def test_refine_false_keeps_ratios_and_linear_case_exact():
    m = torch.linspace(0.05, 0.2375, 50, dtype=torch.float64)
    z = torch.stack([m, 2 * m, 4 * m], dim=-1).reshape(1, 50, 3, 1)  # linear, ratios 1/2
    r0 = torch.tensor([[0.4, 0.7]], dtype=torch.float64)
    c, r = solve_mitsunaga_nayar(z, r0, order=1, refine_ratios=False)
    assert torch.equal(r, r0) and c.tolist() == [[[0.0, 1.0]]]
    _, r = solve_mitsunaga_nayar(z, r0, order=1)
    torch.testing.assert_close(r, torch.full_like(r0, 0.5))
    # order 3 on linear data: the fit recovers g(z) = z (c = 0, 1, 0, 0) from the true ratios
    c, _ = solve_mitsunaga_nayar(z, torch.full_like(r0, 0.5), order=3, refine_ratios=False)
    torch.testing.assert_close(c, torch.tensor([[[0.0, 1.0, 0.0, 0.0]]], dtype=torch.float64), atol=1e-9, rtol=0)


def test_frame_order_does_not_matter():
    x, t, _ = _stack("dorf")
    perm = torch.tensor([2, 0, 3, 1])
    a = calibrate_mitsunaga_nayar(x, t)
    b = calibrate_mitsunaga_nayar(x[:, perm], t[:, perm])
    torch.testing.assert_close(a, b, atol=1e-10, rtol=0)


def test_batched_equals_per_stack(dtype):
    x1, t1, _ = _stack("gamma", seed=1, dtype=dtype)
    x2, t2, _ = _stack("dorf", seed=2, dtype=dtype)
    x, t = torch.cat([x1, x2]), torch.cat([t1, t2 * 3.0])
    batched = calibrate_mitsunaga_nayar(x, t)
    single = torch.cat([calibrate_mitsunaga_nayar(x1, t1), calibrate_mitsunaga_nayar(x2, t2 * 3.0)])
    tol = 1e-10 if dtype == torch.float64 else 1e-5
    torch.testing.assert_close(batched, single, atol=tol, rtol=0)


def test_empty_batch():
    assert calibrate_mitsunaga_nayar(torch.zeros(0, 3, 3, 8, 8), torch.ones(0, 3)).shape == (0, 3, 256)


def test_module_equals_function_and_registry():
    x, t, _ = _stack("dorf", dtype=torch.float32)
    cfg = {"order": 4, "samples": 500, "max_iter": 5, "tol": 0.0, "refine_ratios": True, "ratio_update": "mean",
           "levels": 128}
    op = CalibrateMitsunagaNayar(**cfg)
    assert op.get_config() == cfg
    torch.testing.assert_close(op(x, t), calibrate_mitsunaga_nayar(x, t, **cfg), atol=0, rtol=0)
    kw = [k for k, p in inspect.signature(calibrate_mitsunaga_nayar).parameters.items() if p.kind == p.KEYWORD_ONLY]
    assert list(op.get_config()) == kw
    spec = get_op("calibration.mitsunaga_nayar")
    assert spec.cls is CalibrateMitsunagaNayar and spec.function is calibrate_mitsunaga_nayar
    assert spec.inputs == ("images", "exposure") and spec.outputs == ("response",)
    built = build_op("calibration.mitsunaga_nayar", {"order": 5})
    assert built.get_config()["order"] == 5 and "refine_ratios=False" in built.extra_repr()
    with pytest.raises(ConfigError, match="order"):
        CalibrateMitsunagaNayar(order=0)
    with pytest.raises(ConfigError, match="ratio_update: expected one of"):
        CalibrateMitsunagaNayar(ratio_update="median")
    with pytest.raises(ConfigError, match="refine_ratios: expected a bool"):
        CalibrateMitsunagaNayar(refine_ratios=1)
    with pytest.raises(ConfigError, match="tol"):
        CalibrateMitsunagaNayar(tol=-1.0)


def test_inputs_not_modified():
    x, t, _ = _stack("dorf")
    x0, t0 = x.clone(), t.clone()
    calibrate_mitsunaga_nayar(x, t)
    z = gather_samples(x, sample_grid(x, samples=200))
    r = t[:, :-1] / t[:, 1:]
    z0, r0 = z.clone(), r.clone()
    solve_mitsunaga_nayar(z, r)
    assert torch.equal(x, x0) and torch.equal(t, t0) and torch.equal(z, z0) and torch.equal(r, r0)


def test_bad_inputs():
    x, t, _ = _stack("dorf", dtype=torch.float32)
    with pytest.raises(ShapeError, match=r"at least 2 exposures \(N >= 2\)"):
        calibrate_mitsunaga_nayar(x[:, :1], t[:, :1])
    with pytest.raises(ShapeError, match=r"\(B, N, C, H, W\)"):
        calibrate_mitsunaga_nayar(x[0], t)
    with pytest.raises(DTypeError, match="floating-point"):
        calibrate_mitsunaga_nayar((x * 255).to(torch.int16), t)
    nan = x.clone()
    nan[0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueRangeError, match="NaN"):
        calibrate_mitsunaga_nayar(nan, t)
    with pytest.raises(ExposureError, match="distinct"):
        calibrate_mitsunaga_nayar(x, torch.tensor([[1.0, 1.0, 4.0, 16.0]]))
    with pytest.raises(ExposureError, match="> 0"):
        calibrate_mitsunaga_nayar(x, torch.tensor([[0.25, 0.0, 4.0, 16.0]]))
    with pytest.raises(ConfigError, match="order"):
        calibrate_mitsunaga_nayar(x, t, order=0)
    with pytest.raises(ConfigError, match="levels"):
        calibrate_mitsunaga_nayar(x, t, levels=2)
    with pytest.raises(ValueRangeError, match="well exposed"):
        calibrate_mitsunaga_nayar(torch.full((1, 2, 1, 8, 8), 0.99), torch.tensor([[1.0, 2.0]]), samples=16)
    z = gather_samples(x, sample_grid(x, samples=100))
    r = t[:, :-1] / t[:, 1:]
    with pytest.raises(ExposureError, match=r"ratios: expected shape \(B, N - 1\)"):
        solve_mitsunaga_nayar(z, t)
    with pytest.raises(ExposureError, match="finite exposure ratios > 0"):
        solve_mitsunaga_nayar(z, -r)
    with pytest.raises(ShapeError, match=r"\(B, P, N, C\)"):
        solve_mitsunaga_nayar(z[0], r)
    with pytest.raises(ValueRangeError, match=r"\[0, 1\]"):
        solve_mitsunaga_nayar(z * 2.0, r)


def test_agrees_with_debevec_on_the_real_memorial_stack(data_dir):
    """No ground truth on real data: the default curve (true EXIF-like times, no refinement) must agree with an
    independent method, Debevec with 300 grid samples and lambda 30 (measured 0.029 inverse-CRF RMSE)."""
    from torchhdr import metrics
    from torchhdr.calibration import calibrate_debevec
    from torchhdr.io import read_stack

    s = read_stack(data_dir / "stacks" / "memorial")
    im, ex = s.images[None], s.exposure[None].float()
    ref = calibrate_debevec(im, ex, samples=300, smoothness=30.0)
    g = calibrate_mitsunaga_nayar(im, ex)
    assert float(metrics.inverse_crf_rmse(g, ref)[0]) <= 0.04
