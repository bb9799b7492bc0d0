"""Tests of torchhdr.calibration.grossberg_nayar: response from IMFs (histograms only) with the inverse EMoR model.

Bounds are inverse-CRF RMSE (torchhdr.metrics, g(1) = 1 units). For scale: the mean inverse EMoR curve g0 alone
(what the prior gives without data) is 0.034 .. 0.12 away from the test curves (0.05 median over DoRF), so the
bounds below (0.008 per curve, 0.006 median) are 5-15x tighter than "no information"; measured values are noted.
"""

from __future__ import annotations

import inspect
import pathlib
import sys

import numpy as np
import pytest
import torch

from torchhdr.calibration import (
    CalibrateGrossbergNayar,
    calibrate_debevec,
    calibrate_grossberg_nayar,
    grossberg_nayar_imfs,
    invemor_lut,
    solve_grossberg_nayar,
)
from torchhdr.core.errors import (
    ConfigError,
    DeviceError,
    DTypeError,
    ExposureError,
    ShapeError,
    ValueRangeError,
)
from torchhdr.metrics import inverse_crf_rmse
from torchhdr.pipeline import build_op, get_op
from torchhdr.testing import response_dorf, synthetic_stack

from ..conftest import REPO, need

DORF = (0, 44, 111, 156)
MAX_RMSE = 0.008
#: rows of the memorial frames that hold constant (0, 0, 255) bars in some frames (up to 30 at the top, 20 at the
#: bottom): not scene content, they shift the histograms (see test_memorial_*)
MEMORIAL_ROWS = slice(32, 736)


@pytest.fixture(scope="module")
def basis(data_dir):
    from torchhdr.io import read_invemor

    return read_invemor(need(data_dir / "crf" / "emor" / "invemor.txt"))


@pytest.fixture(scope="module")
def dorf_path(data_dir):
    return str(need(data_dir / "crf" / "dorf" / "dorf_201_curves.npz"))


def _stack(response="gamma", seed=0, dtype=torch.float32, device="cpu", **kw):
    kw = {"frames": 5, "stops": 1.0, "height": 48, "width": 64, **kw}
    return synthetic_stack(generator=seed, response=response, dtype=dtype, device=device, **kw)


def _rmse(est: torch.Tensor, truth: torch.Tensor) -> float:
    return float(inverse_crf_rmse(est.double().cpu(), truth.double().cpu()).max())


def _monotone(lut: torch.Tensor) -> bool:
    return bool((lut.diff(dim=-1) >= 0).all())


# ---------------------------------------------------------------- accuracy against ground truth


@pytest.mark.parametrize("noise", [None, (0.01, 0.001)], ids=["clean", "noisy"])
def test_recovers_gamma(basis, device, dtype, noise):
    s = _stack(dtype=dtype, device=device, noise=noise)
    lut = calibrate_grossberg_nayar(s.images, s.exposure, basis=basis.to(device))
    assert lut.shape == (1, 3, 256) and lut.dtype == dtype and lut.device == s.images.device
    assert _monotone(lut) and bool((lut[..., 0] == 0).all())
    torch.testing.assert_close(lut[..., 128], torch.ones(1, 3, dtype=dtype, device=device))  # g(z_mid) = 1
    r = _rmse(lut, s.inverse_response)
    assert r <= MAX_RMSE, r  # measured 0.0033 clean, 0.0035 noisy (f32 and f64); mean curve alone: 0.049


@pytest.mark.parametrize("index", DORF)
@pytest.mark.parametrize("noise", [None, (0.01, 0.001)], ids=["clean", "noisy"])
def test_recovers_dorf_curves(basis, dorf_path, index, noise):
    s = _stack(response=response_dorf(dorf_path, index), noise=noise)
    lut = calibrate_grossberg_nayar(s.images, s.exposure, basis=basis)
    assert _monotone(lut)
    r = _rmse(lut, s.inverse_response)
    # measured clean / noisy: dorf[0] 0.0017 / 0.0020, [44] 0.0030 / 0.0031, [111] 0.0026 / 0.0026,
    # [156] 0.0041 / 0.0039; the mean curve alone: 0.066, 0.050, 0.044, 0.119
    assert r <= MAX_RMSE, r


def _eval_data():
    """scripts/eval_calibration.py's static protocol (log-uniform irradiance, 5 exposures 1 stop apart)."""
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import eval_calibration as ev
    finally:
        sys.path.pop(0)
    return ev


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_dorf_median_on_eval_protocol(basis, dorf_path, noise):
    """41 DoRF curves, 32 x 32 log-uniform samples (the protocol of scripts/eval_calibration.py)."""
    ev = _eval_data()
    idx = np.unique(np.linspace(0, 200, 41).round().astype(int)).tolist()
    curves = [response_dorf(dorf_path, i) for i in idx]
    truth = torch.stack([c.inverse_lut(256, dtype=torch.float64) for c in curves]).unsqueeze(1)
    exposure = torch.tensor(ev.EXPOSURES, dtype=torch.float32).expand(len(idx), -1).contiguous()
    g = torch.Generator().manual_seed(0 if noise == 0 else 1)
    images = ev.make_stacks(curves, ev.irradiance("loguniform", len(idx), 32, g, None), noise, g)
    ours = inverse_crf_rmse(calibrate_grossberg_nayar(images, exposure, basis=basis).double(), truth).numpy()
    # measured median / p90: 0.0026 / 0.0052 (noise 0), 0.0040 / 0.0073 (noise 0.01); mean curve median 0.051
    assert np.median(ours) <= 0.006, np.median(ours)
    assert np.quantile(ours, 0.9) <= 0.012, np.quantile(ours, 0.9)
    if noise > 0:  # histograms average the noise out; pixel samples do not (Debevec median measured 0.026)
        deb = inverse_crf_rmse(calibrate_debevec(images, exposure).double(), truth).numpy()
        assert np.median(ours) < 0.5 * np.median(deb), (np.median(ours), np.median(deb))


def test_frame_order_does_not_matter(basis):
    s = _stack(response="sigmoid")
    perm = torch.tensor([3, 0, 4, 1, 2])
    torch.testing.assert_close(
        calibrate_grossberg_nayar(s.images[:, perm], s.exposure[:, perm], basis=basis),
        calibrate_grossberg_nayar(s.images, s.exposure, basis=basis),
        rtol=0, atol=0,
    )


def test_needs_no_pixel_correspondences(basis):
    """Without a mask the curve depends only on the histograms: shuffling every frame's pixels changes nothing."""
    s = _stack()
    x = s.images.flatten(-2)
    gen = torch.Generator().manual_seed(5)
    shuffled = torch.stack([x[:, i][..., torch.randperm(x.shape[-1], generator=gen)] for i in range(x.shape[1])], 1)
    out = calibrate_grossberg_nayar(shuffled.reshape(s.images.shape), s.exposure, basis=basis)
    torch.testing.assert_close(out, calibrate_grossberg_nayar(s.images, s.exposure, basis=basis), rtol=0, atol=0)
    assert _rmse(out, s.inverse_response) <= MAX_RMSE


def test_mask_removes_non_scene_content(basis):
    """Constant bars of different heights in some frames (as in the memorial stack) bias the histograms; masking
    them restores the accuracy, and masking equals cropping."""
    s = _stack(height=64)
    bars = s.images.clone()
    rows = (0, 12, 0, 6, 9)
    for n, r in enumerate(rows):
        bars[:, n, :, :r] = torch.tensor([0.0, 0.0, 1.0]).reshape(1, 3, 1, 1)
    r_bars = _rmse(calibrate_grossberg_nayar(bars, s.exposure, basis=basis), s.inverse_response)
    mask = torch.ones(1, 5, 1, 64, 64, dtype=torch.bool)
    mask[..., :12, :] = False
    masked = calibrate_grossberg_nayar(bars, s.exposure, mask, basis=basis)
    cropped = calibrate_grossberg_nayar(bars[..., 12:, :], s.exposure, basis=basis)
    torch.testing.assert_close(masked, cropped, rtol=0, atol=0)
    r_mask = _rmse(masked, s.inverse_response)
    assert r_mask <= MAX_RMSE, r_mask  # measured 0.0034 (0.0033 without bars)
    assert r_bars > 3 * r_mask, (r_bars, r_mask)  # measured 0.057


def test_solver_recovers_coefficients_of_exact_imfs(basis):
    """g = g0 + H c_true, exact IMFs tau = g^{-1}(k g(z)): the solver returns c_true (no prior)."""
    c_true = torch.tensor([[[0.6, -0.3, 0.15]]], dtype=torch.float64)
    g = invemor_lut(c_true, basis, levels=4096)[0, 0]
    assert bool((g.diff() > 0).all())
    xs = torch.linspace(0, 1, 4096, dtype=torch.float64)
    z = torch.linspace(0.05, 0.95, 91, dtype=torch.float64)
    gz = torch.from_numpy(np.interp(z.numpy(), xs.numpy(), g.numpy()))
    k = torch.tensor([[2.0, 0.5, 4.0]], dtype=torch.float64)
    tau = torch.stack([torch.from_numpy(np.interp((kk * gz).numpy(), g.numpy(), xs.numpy())) for kk in k[0]])
    ok = (tau > 0.02) & (tau < 0.98) & (k[0, :, None] * gz < 1)
    zz = z.expand(3, -1).reshape(1, 3, 1, 91)
    c = solve_grossberg_nayar(zz, tau.reshape(1, 3, 1, 91), k, ok.double().reshape(1, 3, 1, 91), basis,
                              coefficients=3, smoothness=0.0)
    torch.testing.assert_close(c, c_true, atol=1e-4, rtol=0)  # measured 3.4e-6 (interpolation of tau)


def test_invemor_lut_is_the_mean_curve_at_zero(basis, device, dtype):
    b = basis.to(device)
    lut = invemor_lut(torch.zeros(2, 3, 4, dtype=dtype, device=device), b, levels=1024)
    assert lut.shape == (2, 3, 1024) and lut.dtype == dtype
    torch.testing.assert_close(lut[0, 0].double().cpu(), basis.g0, atol=1e-6, rtol=0)  # same grid
    assert float(lut[..., 0].abs().max()) == 0.0 and bool((lut[..., -1] == 1).all())


# ---------------------------------------------------------------- the real memorial stack


@pytest.fixture(scope="module")
def memorial(data_dir):
    from torchhdr.io import read_stack

    s = read_stack(need(data_dir / "stacks" / "memorial"))
    return s.images[None], s.exposure[None].float()


def test_memorial_agrees_with_debevec(memorial, basis):
    """No ground truth on real data: compare with an independent method on the same frames, Debevec with 300 grid
    samples and lambda 30 (as the Mitsunaga & Nayar test). The bar rows are cropped (not scene content).
    Measured mean over channels 0.027 (R 0.010, G 0.025, B 0.045); Robertson vs the same Debevec: 0.034."""
    im, ex = memorial
    im = im[..., MEMORIAL_ROWS, :]
    ref = calibrate_debevec(im, ex, samples=300, smoothness=30.0)
    lut = calibrate_grossberg_nayar(im, ex, basis=basis)
    assert lut.shape == (1, 3, 256) and _monotone(lut) and bool(torch.isfinite(lut).all())
    assert float(inverse_crf_rmse(lut, ref)[0]) <= 0.04
    per_channel = [float(inverse_crf_rmse(lut[:, i : i + 1], ref[:, i : i + 1])[0]) for i in range(3)]
    assert max(per_channel) <= 0.06, per_channel


def test_memorial_bars_bias_unless_masked(memorial, basis):
    """The uncropped stack: the bars push the blue curve away (measured 0.099 vs Debevec, cropped 0.045); a mask
    over the bar rows gives the cropped result exactly."""
    im, ex = memorial
    mask = torch.zeros(1, 1, 1, im.shape[-2], 1, dtype=torch.bool)
    mask[..., MEMORIAL_ROWS, :] = True
    masked = calibrate_grossberg_nayar(im, ex, mask.expand(1, im.shape[1], 1, -1, im.shape[-1]), basis=basis)
    cropped = calibrate_grossberg_nayar(im[..., MEMORIAL_ROWS, :], ex, basis=basis)
    torch.testing.assert_close(masked, cropped, rtol=0, atol=0)
    ref = calibrate_debevec(im[..., MEMORIAL_ROWS, :], ex, samples=300, smoothness=30.0)
    raw = calibrate_grossberg_nayar(im, ex, basis=basis)
    assert _monotone(raw)

    def blue(g):
        return float(inverse_crf_rmse(g[:, 2:], ref[:, 2:])[0])

    assert blue(raw) > 1.5 * blue(cropped), (blue(raw), blue(cropped))


# ---------------------------------------------------------------- output form, batching, module


def test_monotone_for_every_setting(basis):
    s = _stack(response="sigmoid", noise=(0.02, 0.002), seed=4)
    for m, smooth, ridge in ((1, 0.0, 0.0), (3, 1e-9, 0.0), (11, 0.0, 1e-6), (25, 1e-8, 0.0)):
        lut = calibrate_grossberg_nayar(s.images, s.exposure, basis=basis, coefficients=m, smoothness=smooth,
                                        ridge=ridge, levels=128)
        assert lut.shape == (1, 3, 128) and _monotone(lut) and bool(torch.isfinite(lut).all()), (m, smooth)
        assert bool((lut[..., 0] == 0).all())


def test_batched_equals_per_stack(basis, dorf_path):
    a = _stack(seed=0)
    b = _stack(seed=3, response=response_dorf(dorf_path, 111))
    images = torch.cat([a.images, b.images])
    exposure = torch.cat([a.exposure, 3.0 * b.exposure])
    out = calibrate_grossberg_nayar(images, exposure, basis=basis)
    torch.testing.assert_close(out[:1], calibrate_grossberg_nayar(a.images, a.exposure, basis=basis))
    torch.testing.assert_close(out[1:], calibrate_grossberg_nayar(b.images, 3.0 * b.exposure, basis=basis))
    assert calibrate_grossberg_nayar(images[:0], exposure[:0], basis=basis).shape == (0, 3, 256)


def test_imfs_shapes_and_ratios():
    s = _stack(frames=3)
    perm = torch.tensor([2, 0, 1])
    z, tau, k, w = grossberg_nayar_imfs(s.images[:, perm], s.exposure[:, perm])
    assert z.shape == tau.shape == w.shape == (1, 4, 3, 256) and k.shape == (1, 4)
    torch.testing.assert_close(k, torch.tensor([[2.0, 2.0, 0.5, 0.5]], dtype=torch.float64))
    assert bool((tau.diff(dim=-1) >= 0).all()) and bool((w >= 0).all())
    used = w > 0
    assert bool(((z[used] > 0.02) & (tau[used] > 0.02) & (tau[used] < 0.98)).all())


def test_module_equals_function_and_config(basis, data_dir):
    s = _stack()
    path = str(data_dir / "crf" / "emor" / "invemor.txt")
    op = CalibrateGrossbergNayar(basis=path, coefficients=7, low=0.05)
    ref = calibrate_grossberg_nayar(s.images, s.exposure, basis=basis, coefficients=7, low=0.05)
    torch.testing.assert_close(op(s.images, s.exposure), ref, rtol=0, atol=0)
    torch.testing.assert_close(CalibrateGrossbergNayar(basis=basis, coefficients=7, low=0.05)(s.images, s.exposure),
                               ref, rtol=0, atol=0)
    params = inspect.signature(calibrate_grossberg_nayar).parameters
    kwonly = [k for k, p in params.items() if p.kind is p.KEYWORD_ONLY]
    assert list(op.get_config()) == kwonly
    assert CalibrateGrossbergNayar().get_config() == {k: params[k].default for k in kwonly}
    assert "coefficients=7" in repr(op) and path in repr(op)
    assert "InvEMoRBasis(M=25, K=1024)" in repr(CalibrateGrossbergNayar(basis=basis))
    rebuilt = build_op("calibration.grossberg_nayar", op.get_config())
    torch.testing.assert_close(rebuilt(s.images, s.exposure), ref, rtol=0, atol=0)
    spec = get_op("calibration.grossberg_nayar")
    assert spec.inputs == ("images", "exposure") and spec.outputs == ("response",) and spec.optional_inputs == ("mask",)
    assert op.state_dict() == {}  # the basis is a non-persistent buffer


def test_module_moves_basis_with_to(basis, device):
    s = _stack(device=device)
    op = CalibrateGrossbergNayar(basis=basis).to(device)
    assert op.basis_functions.device == s.images.device
    out = op(s.images, s.exposure)
    assert out.device == s.images.device and _rmse(out, s.inverse_response) <= MAX_RMSE


def test_inputs_not_modified(basis):
    s = _stack()
    images, exposure = s.images.clone(), s.exposure.clone()
    mask = torch.ones(1, 5, 1, 48, 64, dtype=torch.bool)
    calibrate_grossberg_nayar(s.images, s.exposure, mask, basis=basis)
    assert torch.equal(images, s.images) and torch.equal(exposure, s.exposure) and bool(mask.all())


# ---------------------------------------------------------------- bad input


def test_bad_inputs(basis):
    s = _stack()
    x, t = s.images, s.exposure
    with pytest.raises(ShapeError, match="N >= 2"):
        calibrate_grossberg_nayar(x[:, :1], t[:, :1], basis=basis)
    with pytest.raises(ExposureError, match="distinct"):
        calibrate_grossberg_nayar(x, torch.ones_like(t), basis=basis)
    with pytest.raises(ExposureError):
        calibrate_grossberg_nayar(x, t[:, :3], basis=basis)
    with pytest.raises(ValueRangeError, match="usable IMF equations"):
        calibrate_grossberg_nayar(torch.ones_like(x), t, basis=basis)  # all frames saturated
    with pytest.raises(ValueRangeError, match="usable IMF equations"):
        calibrate_grossberg_nayar(torch.zeros_like(x), t, basis=basis)  # all black
    bad = x.clone()
    bad[0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueRangeError):
        calibrate_grossberg_nayar(bad, t, basis=basis)
    with pytest.raises(DTypeError):
        calibrate_grossberg_nayar((x * 255).to(torch.int16), t, basis=basis)
    with pytest.raises(DTypeError, match="bool"):
        calibrate_grossberg_nayar(x, t, torch.ones(1, 5, 1, 48, 64), basis=basis)
    with pytest.raises(ShapeError):
        calibrate_grossberg_nayar(x, t, torch.ones(1, 4, 1, 48, 64, dtype=torch.bool), basis=basis)


def test_bad_configuration(basis):
    s = _stack(frames=3)
    x, t = s.images, s.exposure
    for m in (0, 26, 2.5, True):
        with pytest.raises(ConfigError, match="coefficients"):
            calibrate_grossberg_nayar(x, t, basis=basis, coefficients=m)
        with pytest.raises(ConfigError, match="coefficients"):
            CalibrateGrossbergNayar(basis=basis, coefficients=m)
    with pytest.raises(ConfigError, match="basis: expected the inverse EMoR basis"):
        calibrate_grossberg_nayar(x, t)
    with pytest.raises(ConfigError, match="basis"):
        CalibrateGrossbergNayar()(x, t)  # builds with the defaults, needs a basis to run
    with pytest.raises(ConfigError, match="not a path"):
        calibrate_grossberg_nayar(x, t, basis="invemor.txt")
    from torchhdr.core.errors import StackReadError
    from torchhdr.io.emor import EMoRBasis

    forward = EMoRBasis(basis.B, basis.g0, basis.hinv)
    with pytest.raises(ConfigError, match="forward EMoR basis"):
        calibrate_grossberg_nayar(x, t, basis=forward)
    with pytest.raises(ConfigError, match="forward EMoR basis"):
        CalibrateGrossbergNayar(basis=forward)
    with pytest.raises(StackReadError):
        CalibrateGrossbergNayar(basis=str(pathlib.Path("no/such/invemor.txt")))
    with pytest.raises(ConfigError, match="low < high"):
        CalibrateGrossbergNayar(low=0.9, high=0.1)
    with pytest.raises(ConfigError, match="smoothness"):
        calibrate_grossberg_nayar(x, t, basis=basis, smoothness=-1.0)
    with pytest.raises(ConfigError, match="ridge"):
        CalibrateGrossbergNayar(ridge=-1e-3)
    with pytest.raises(ConfigError, match="levels"):
        calibrate_grossberg_nayar(x, t, basis=basis, levels=2)
    if torch.cuda.is_available():
        with pytest.raises(DeviceError):
            calibrate_grossberg_nayar(x.cuda(), t.cuda(), basis=basis)
