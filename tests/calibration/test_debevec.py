"""Tests of torchhdr.calibration.debevec against colour-hdri's reference arrays, OpenCV and synthetic ground truth."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
import torch

from torchhdr.calibration import (
    CalibrateDebevec,
    calibrate_debevec,
    debevec_level_weights,
    finalize_log_response,
    gather_samples,
    isotonic_increasing,
    sample_grid,
    sample_histogram,
    solve_debevec,
)
from torchhdr.core.errors import ConfigError, DeviceError, DTypeError, ExposureError, ShapeError, ValueRangeError
from torchhdr.pipeline import build_op, get_op

from ..conftest import need
from ._synth import inverse_crf_rmse, synthetic_stack, to_tensor, true_inverse

REF = ("reference", "colour_hdri")


def _colour_log_exposure(times: np.ndarray) -> np.ndarray:
    """colour-hdri's test passes log(1 / average_luminance(N=8, t, ISO=100)) = log(t * 100 / (12.5 * 8^2))."""
    return np.log(times * 100.0 / (12.5 * 8.0**2))


def _frobisher_tensor(u8: np.ndarray, dtype=torch.float64, device="cpu") -> torch.Tensor:
    return torch.from_numpy(u8).permute(0, 3, 1, 2).unsqueeze(0).to(device=device, dtype=dtype) / 255.0


# ---------------------------------------------------------------- weights


def test_level_weights():
    hat = debevec_level_weights(256, weights="hat")
    k = torch.arange(256, dtype=torch.float64)
    assert torch.allclose(hat, torch.where(k <= 127, k, 255 - k) / 255)
    cv = debevec_level_weights(256, weights="opencv")
    assert cv[0] == 1e-6 and cv[255] == 1e-6 and cv[1] == 1 and cv[127] == 127 and cv[128] == 127 and cv[254] == 1
    col = debevec_level_weights(256, weights="colour")
    z = torch.linspace(0, 1, 256, dtype=torch.float64)
    expect = torch.where(z <= 0.5, z - 0.01, 0.99 - z)
    assert torch.allclose(col, (expect / expect.max()).clamp_min(0))
    assert col[:3].tolist() == [0.0, 0.0, 0.0] and col[2:].gt(0).sum() == 250  # levels 3..252 weigh > 0
    with pytest.raises(ConfigError, match="weights: expected one of 'hat', 'opencv', 'colour'"):
        debevec_level_weights(256, weights="triangle")


# ---------------------------------------------------------------- parity with colour-hdri (REQUIRED)


def test_solve_reproduces_colour_hdri_g_solve(data_dir, device):
    ref_dir = data_dir.joinpath(*REF)
    samples = np.load(need(ref_dir / "sampling" / "test_samples_Grossberg2003.npy"))  # (1000, 3 frames, 3 ch)
    z = torch.from_numpy(samples / 255.0).unsqueeze(0).to(device)
    log_t = torch.from_numpy(_colour_log_exposure(np.array([1 / 8, 1.0, 8.0]))).unsqueeze(0).to(device)
    log_g, log_e = solve_debevec(z, log_t, smoothness=30.0, levels=256, weights="colour")
    assert log_g.shape == (1, 3, 256) and log_e.shape == (1, 1000, 3)
    for c in range(3):
        g_ref = np.load(need(ref_dir / "calibration" / f"test_g_solve_g_{c}.npy"))
        le_ref = np.load(need(ref_dir / "calibration" / f"test_g_solve_lE_{c}.npy"))
        # same gauge as colour-hdri (row g(128) = 0), same minimum-norm zeros where nothing constrains g / lE
        np.testing.assert_allclose(log_g[0, c].cpu().numpy(), g_ref, atol=1e-6, rtol=0)
        np.testing.assert_allclose(log_e[0, :, c].cpu().numpy(), le_ref, atol=1e-6, rtol=0)


def test_own_histogram_sampling_within_2_percent_of_colour_hdri(data_dir, frobisher_u8, frobisher_times):
    """2% := max over levels with colour weight > 0 (3..252) of |exp(g_ours) - exp(g_ref)| / (max - min of
    exp(g_ref) over those levels), per channel."""
    ref_dir = data_dir.joinpath(*REF)
    x = _frobisher_tensor(frobisher_u8, torch.float32)
    t = torch.tensor(frobisher_times, dtype=torch.float32).unsqueeze(0)
    lut = calibrate_debevec(x, t, samples=1000, sampling="histogram", smoothness=30.0, levels=256, weights="colour")
    assert lut.shape == (1, 3, 256) and lut.dtype == torch.float32
    well = debevec_level_weights(256, weights="colour").numpy() > 0
    for c in range(3):
        g_ref = np.exp(np.load(need(ref_dir / "calibration" / f"test_g_solve_g_{c}.npy")))
        ours = lut[0, c].double().numpy()
        err = np.abs(ours - g_ref)[well].max() / (g_ref[well].max() - g_ref[well].min())
        assert err < 0.02, f"channel {c}: {err:.3%}"
    # the raw solve on our own samples is the reference itself, to the solver's precision
    z = sample_histogram(x.double(), samples=1000, levels=256)
    log_t = torch.from_numpy(_colour_log_exposure(frobisher_times)).unsqueeze(0)
    log_g, _ = solve_debevec(z, log_t, smoothness=30.0, weights="colour")
    for c in range(3):
        g_ref = np.load(ref_dir / "calibration" / f"test_g_solve_g_{c}.npy")
        np.testing.assert_allclose(log_g[0, c].numpy(), g_ref, atol=1e-6, rtol=0)


# ---------------------------------------------------------------- exactness of the solver


def _full_system(z_idx: np.ndarray, log_t: np.ndarray, lam: float, w: np.ndarray):
    """The (P N + 1 + L - 2) x (L + P) system of eq. 3.8 as written in Debevec's code (one channel)."""
    p, n = z_idx.shape
    n_lev = len(w)
    a = np.zeros((p * n + 1 + n_lev - 2, n_lev + p))
    b = np.zeros(a.shape[0])
    k = 0
    for i in range(p):
        for j in range(n):
            wij = w[z_idx[i, j]]
            a[k, z_idx[i, j]] = wij
            a[k, n_lev + i] = -wij
            b[k] = wij * log_t[j]
            k += 1
    a[k, n_lev // 2] = 1.0
    k += 1
    for i in range(1, n_lev - 1):
        a[k, i - 1 : i + 2] = lam * w[i] * np.array([1.0, -2.0, 1.0])
        k += 1
    return a, b


@pytest.mark.parametrize("weights", ["hat", "opencv", "colour"])
def test_solver_equals_min_norm_lstsq(weights):
    rng = np.random.default_rng(3)
    n_lev, p, n = 32, 40, 3
    z_idx = rng.integers(0, n_lev, size=(p, n))
    z_idx[0] = 0  # a sample whose observations all weigh 0 (hat / colour)
    z_idx[1] = n_lev // 2  # a sample that only sees one level
    log_t = np.log([0.3, 1.0, 2.5])
    lam = 2.0
    w = debevec_level_weights(n_lev, weights=weights).numpy()
    a, b = _full_system(z_idx, log_t, lam, w)
    sol = np.linalg.lstsq(a, b, rcond=None)[0]
    z = torch.from_numpy(z_idx / (n_lev - 1)).reshape(1, p, n, 1)
    log_g, log_e = solve_debevec(z, torch.from_numpy(log_t).unsqueeze(0), smoothness=lam, levels=n_lev, weights=weights)
    np.testing.assert_allclose(log_g[0, 0].numpy(), sol[:n_lev], atol=1e-8)
    np.testing.assert_allclose(log_e[0, :, 0].numpy(), sol[n_lev:], atol=1e-8)


def test_solver_without_smoothness_fits_consistent_data_exactly():
    # lambda = 0 and exposures 3 levels apart on a log-linear camera: the data only link levels 3 apart, so the
    # system is singular beyond the gauge (pseudo-inverse path); the fit must still be exact and finite.
    n_lev = 32
    log_t = np.array([0.0, 0.3, 0.6])  # g(k) = 0.1 (k - 16): each exposure step moves a sample by 3 levels
    base = np.arange(1, n_lev - 7)
    z_idx = np.stack([base, base + 3, base + 6], 1)
    z = torch.from_numpy(z_idx / (n_lev - 1)).reshape(1, -1, 3, 1)
    log_g, log_e = solve_debevec(z, torch.from_numpy(log_t).unsqueeze(0), smoothness=0.0, levels=n_lev)
    assert torch.isfinite(log_g).all() and torch.isfinite(log_e).all()
    g = log_g[0, 0].numpy()
    resid = g[z_idx] - log_e[0, :, 0].numpy()[:, None] - log_t[None, :]
    assert np.abs(resid).max() < 1e-9
    assert abs(g[n_lev // 2]) < 1e-9


# ---------------------------------------------------------------- synthetic known response


@pytest.mark.parametrize(
    "kwargs,limit",
    [
        ({}, 0.02),  # defaults: OpenCV grid of 70 points, hat weights, lambda 10
        ({"sampling": "histogram", "samples": 1000, "smoothness": 30.0, "weights": "colour"}, 0.02),
        ({"sampling": "random", "samples": 150, "seed": 3}, 0.02),
    ],
    ids=["grid", "histogram-colour", "random"],
)
def test_recovers_known_response(kwargs, limit, device, dtype):
    stack, times = synthetic_stack(seed=1)
    x = to_tensor(stack, dtype, device)
    t = torch.from_numpy(times).to(device=device, dtype=dtype).unsqueeze(0)
    lut = calibrate_debevec(x, t, **kwargs)
    assert lut.shape == (1, 3, 256) and lut.dtype == dtype and lut.device.type == device.type
    rmse = inverse_crf_rmse(lut[0].double().cpu().numpy(), true_inverse())
    assert rmse <= limit, f"inverse-CRF RMSE {rmse:.4f}"


def test_no_worse_than_opencv_on_synthetic_stack():
    cv2 = pytest.importorskip("cv2")
    truth = true_inverse()
    ours, theirs = [], []
    for seed in range(3):
        stack, times = synthetic_stack(seed=seed)
        lut = calibrate_debevec(to_tensor(stack), torch.from_numpy(times).unsqueeze(0))
        ours.append(inverse_crf_rmse(lut[0].double().numpy(), truth))
        cv_lut = cv2.createCalibrateDebevec(70, 10.0, False).process(list(stack), times.copy())
        theirs.append(inverse_crf_rmse(cv_lut.reshape(256, 3).T.astype(np.float64), truth))
    # same method and grid: the difference is OpenCV's float32 SVD (about 0.1% of the RMSE)
    assert np.mean(ours) <= np.mean(theirs) * 1.01, f"ours {ours} vs OpenCV {theirs}"
    assert max(ours) <= 0.02


def test_opencv_parity_on_memorial(data_dir):
    """Same samples (70-point grid), same weights, same lambda as OpenCV 5.1: the raw log curves agree up to
    OpenCV's float32 SVD (which misses its own g(128) = 0 by ~3e-3)."""
    cv2 = pytest.importorskip("cv2")
    import yaml
    from PIL import Image

    folder = need(data_dir / "stacks" / "memorial")
    meta = yaml.safe_load((folder / "stack.yaml").read_text())
    frames = np.stack([np.asarray(Image.open(folder / f).convert("RGB")) for f in meta["images"]])
    times = np.asarray(meta["exposure_times"], dtype=np.float32)
    cv_log = np.log(cv2.createCalibrateDebevec(70, 10.0, False).process(list(frames), times.copy()))
    cv_log = cv_log.reshape(256, 3).T.astype(np.float64)
    cv_log -= cv_log[:, 128:129]
    x = to_tensor(frames)
    z = gather_samples(x, sample_grid(x, samples=70))
    log_g, _ = solve_debevec(z, torch.from_numpy(times).double().log().unsqueeze(0), smoothness=10.0,
                             weights="opencv")
    assert np.abs(log_g[0].double().numpy() - cv_log).max() < 5e-3
    # the full op departs from OpenCV only where it makes the raw curve monotone (isotonic projection)
    lut = calibrate_debevec(x, torch.from_numpy(times).unsqueeze(0), weights="opencv")[0].double().numpy()
    untouched = np.abs(np.log(lut) - log_g[0].double().numpy()) < 1e-6
    assert untouched[:, 1:-1].mean() > 0.75, untouched.mean(axis=1)
    assert np.abs(np.log(lut) - cv_log)[untouched].max() < 5e-3


# ---------------------------------------------------------------- output properties, finalize, isotonic


def test_output_is_monotone_positive_and_normalised(device):
    stack, times = synthetic_stack(seed=2, noise=3.0)
    x = to_tensor(stack, torch.float64, device)
    t = torch.from_numpy(times).double().unsqueeze(0).to(device)
    for weights in ("hat", "opencv", "colour"):
        lut = calibrate_debevec(x, t, weights=weights, sampling="random", samples=100, seed=0)
        assert bool((lut > 0).all()) and bool((lut.diff(dim=-1) >= 0).all())
        assert torch.allclose(lut[..., 128], torch.ones_like(lut[..., 128]), atol=1e-12)


def _pava(y: list[float]) -> list[float]:
    """Textbook pool-adjacent-violators (unweighted), the reference for isotonic_increasing."""
    blocks: list[list[float]] = []  # [sum, count]
    for v in y:
        blocks.append([v, 1.0])
        while len(blocks) > 1 and blocks[-2][0] / blocks[-2][1] > blocks[-1][0] / blocks[-1][1]:
            s, c = blocks.pop()
            blocks[-1][0] += s
            blocks[-1][1] += c
    out: list[float] = []
    for s, c in blocks:
        out += [s / c] * int(c)
    return out


def test_isotonic_matches_pava(dtype):
    g = torch.Generator().manual_seed(5)
    x = torch.randn(4, 3, 40, generator=g, dtype=torch.float64).cumsum(-1) * 0.3 + torch.randn(4, 3, 40,
                                                                                              generator=g,
                                                                                              dtype=torch.float64)
    y = isotonic_increasing(x.to(dtype))
    assert y.dtype == dtype
    tol = 1e-10 if dtype == torch.float64 else 1e-5
    for b in range(4):
        for c in range(3):
            np.testing.assert_allclose(y[b, c].double().numpy(), _pava(x[b, c].tolist()), atol=tol)
    mono = x.sort(dim=-1).values
    assert torch.allclose(isotonic_increasing(mono), mono, atol=1e-12)


def test_finalize_fills_unconstrained_levels_and_keeps_monotone_ones():
    raw = torch.tensor([[[9.0, 9.0, -2.0, -1.0, 0.0, 0.5, 7.0, 7.0]]], dtype=torch.float64)  # mid = 4
    constrained = torch.tensor([False, False, True, True, True, True, False, False])
    lut = finalize_log_response(raw, constrained=constrained)
    np.testing.assert_allclose(lut.log()[0, 0].numpy(), [-2, -2, -2, -1, 0, 0.5, 0.5, 0.5], atol=1e-12)
    with pytest.raises(ShapeError, match="broadcastable"):
        finalize_log_response(raw, constrained=torch.ones(5, dtype=torch.bool))


# ---------------------------------------------------------------- batching, module, inputs


def test_batched_equals_per_stack(dtype):
    s1, t1 = synthetic_stack(seed=0)
    s2, _ = synthetic_stack(seed=4)
    x = torch.cat([to_tensor(s1, dtype), to_tensor(s2, dtype)])
    t = torch.stack([torch.from_numpy(t1), torch.from_numpy(t1) * 3.0]).to(dtype)
    for kw in ({}, {"sampling": "histogram", "samples": 300}):
        both = calibrate_debevec(x, t, **kw)
        for b in range(2):
            single = calibrate_debevec(x[b : b + 1], t[b : b + 1], **kw)
            tol = 1e-10 if dtype == torch.float64 else 1e-5
            torch.testing.assert_close(both[b : b + 1], single, atol=tol, rtol=tol)
        assert not torch.allclose(both[0], both[1])


def test_empty_batch():
    lut = calibrate_debevec(torch.zeros(0, 3, 3, 16, 16), torch.ones(0, 3))
    assert lut.shape == (0, 3, 256)


def test_random_sampling_reproducible_with_seed():
    stack, times = synthetic_stack(seed=0)
    x, t = to_tensor(stack), torch.from_numpy(times).unsqueeze(0)
    a = calibrate_debevec(x, t, sampling="random", seed=11)
    b = calibrate_debevec(x, t, sampling="random", seed=11)
    c = calibrate_debevec(x, t, sampling="random", seed=12)
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_module_equals_function_and_registry():
    stack, times = synthetic_stack(seed=0)
    x, t = to_tensor(stack), torch.from_numpy(times).unsqueeze(0)
    cfg = {"samples": 120, "sampling": "random", "smoothness": 20.0, "levels": 128, "weights": "colour", "seed": 4}
    op = CalibrateDebevec(**cfg)
    assert op.get_config() == cfg
    torch.testing.assert_close(op(x, t), calibrate_debevec(x, t, **cfg), atol=0, rtol=0)
    kw = [k for k, p in inspect.signature(calibrate_debevec).parameters.items() if p.kind == p.KEYWORD_ONLY]
    assert list(op.get_config()) == kw
    spec = get_op("calibration.debevec")
    assert spec.cls is CalibrateDebevec and spec.function is calibrate_debevec
    assert spec.inputs == ("images", "exposure") and spec.outputs == ("response",)
    built = build_op("calibration.debevec", {"smoothness": 5})
    assert built.get_config()["smoothness"] == 5.0 and "sampling='grid'" in built.extra_repr()
    with pytest.raises(ConfigError, match="weights: expected one of"):
        CalibrateDebevec(weights="gauss")
    with pytest.raises(ConfigError, match="sampling: expected one of"):
        build_op("calibration.debevec", {"sampling": "poisson"})
    with pytest.raises(ConfigError, match="smoothness"):
        CalibrateDebevec(smoothness=-1.0)
    with pytest.raises(ConfigError, match="seed"):
        CalibrateDebevec(seed=1.5)


def test_inputs_not_modified():
    stack, times = synthetic_stack(seed=0)
    x, t = to_tensor(stack), torch.from_numpy(times).unsqueeze(0)
    x0, t0 = x.clone(), t.clone()
    calibrate_debevec(x, t, sampling="histogram")
    z = gather_samples(x, sample_grid(x))
    z0, lt = z.clone(), t.log()
    lt0 = lt.clone()
    solve_debevec(z, lt)
    assert torch.equal(x, x0) and torch.equal(t, t0) and torch.equal(z, z0) and torch.equal(lt, lt0)


def test_bad_inputs():
    x = torch.rand(1, 3, 3, 8, 8)
    t = torch.tensor([[0.25, 1.0, 4.0]])
    with pytest.raises(ShapeError, match=r"at least 2 exposures \(N >= 2\)"):
        calibrate_debevec(x[:, :1], t[:, :1])
    with pytest.raises(ShapeError, match=r"5-D tensor \(B, N, C, H, W\)"):
        calibrate_debevec(x[0], t)
    with pytest.raises(DTypeError, match="floating-point"):
        calibrate_debevec((x * 255).to(torch.int16), t)
    with pytest.raises(ValueRangeError, match="<= 1"):
        calibrate_debevec(x * 2.0, t)
    nan = x.clone()
    nan[0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueRangeError, match="NaN"):
        calibrate_debevec(nan, t)
    with pytest.raises(ExposureError, match="> 0"):
        calibrate_debevec(x, torch.tensor([[0.25, 0.0, 4.0]]))
    with pytest.raises(ExposureError, match="distinct"):
        calibrate_debevec(x, torch.tensor([[1.0, 1.0, 4.0]]))
    with pytest.raises(ExposureError, match=r"expected shape \(B, N\) = \(1, 3\)"):
        calibrate_debevec(x, torch.tensor([0.25, 1.0, 4.0]))
    with pytest.raises(ExposureError, match="required"):
        calibrate_debevec(x, None)
    with pytest.raises(ConfigError, match="levels"):
        calibrate_debevec(x, t, levels=2)
    with pytest.raises(ConfigError, match="samples"):
        calibrate_debevec(x, t, samples=1)
    with pytest.raises(ConfigError, match="x_points"):
        calibrate_debevec(x, t, samples=10000)
    # solve_debevec
    z = torch.rand(1, 10, 3, 3)
    with pytest.raises(ShapeError, match=r"\(B, P, N, C\)"):
        solve_debevec(z[0], t.log())
    with pytest.raises(ShapeError, match=r"log_exposure: expected shape \(B, N\) = \(1, 3\)"):
        solve_debevec(z, t.log()[:, :2])
    with pytest.raises(ExposureError, match="finite"):
        solve_debevec(z, torch.tensor([[0.0, float("-inf"), 1.0]]))
    with pytest.raises(ValueRangeError, match=">= 0"):
        solve_debevec(z - 1.0, t.log())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a second device")
def test_device_mismatch():
    with pytest.raises(DeviceError, match="exposure"):
        calibrate_debevec(torch.rand(1, 3, 3, 8, 8, device="cuda"), torch.tensor([[0.25, 1.0, 4.0]]))
