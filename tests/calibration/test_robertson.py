"""Tests of torchhdr.calibration.robertson against OpenCV's reference curve, cv2 itself and synthetic ground truth."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
import torch

from torchhdr.calibration.robertson import (
    CalibrateRobertson,
    calibrate_robertson,
    robertson_level_weights,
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
from torchhdr.testing import synthetic_stack

from ..conftest import need


def _stack(seed=0, frames=5, stops=1.0, dtype=torch.float32, device="cpu", **kw):
    s = synthetic_stack(generator=seed, response="gamma", frames=frames, stops=stops, height=48, width=64,
                        dtype=dtype, device=device, **kw)
    return s.images, s.exposure, s.inverse_response


def _reference_robertson(z_idx: np.ndarray, t: np.ndarray, w: np.ndarray, iters: int) -> np.ndarray:
    """Plain per-observation iteration of eq. 3.18 / 3.19 (one channel, numpy), OpenCV's start and normalisation."""
    n_lev = len(w)
    g = np.arange(n_lev) / (n_lev // 2)
    card = np.bincount(z_idx.ravel(), minlength=n_lev)
    for _ in range(iters):
        den = (w[z_idx] * t[:, None] ** 2).sum(0)
        e = np.where(den > 0, (w[z_idx] * t[:, None] * g[z_idx]).sum(0) / np.where(den > 0, den, 1), 0)
        num = np.bincount(z_idx.ravel(), weights=(t[:, None] * e[None]).ravel(), minlength=n_lev)
        g = np.where(card > 0, num / np.maximum(card, 1), 0)
        g = g / g[n_lev // 2]
    return g


# ---------------------------------------------------------------- weights


def test_level_weights():
    w = robertson_level_weights(256)
    i = torch.arange(256, dtype=torch.float64)
    x = i / (255 / 4) - 2  # OpenCV's RobertsonWeights: scale exp(-x^2) + shift, zero at both ends
    e4 = math.exp(4.0)
    expect = e4 / (e4 - 1) * torch.exp(-x * x) + 1 / (1 - e4)
    torch.testing.assert_close(w, expect.clamp_min(0), atol=1e-12, rtol=0)
    assert w[0] == 0 and w[255] == 0 and w.max() <= 1 and w[127] > 0.999
    hat = robertson_level_weights(256, weights="hat")
    assert torch.allclose(hat, torch.where(i <= 127, i, 255 - i) / 255)
    with pytest.raises(ConfigError, match="weights: expected one of 'gaussian', 'hat'"):
        robertson_level_weights(256, weights="triangle")


# ---------------------------------------------------------------- OpenCV parity (REQUIRED)


@pytest.fixture(scope="module")
def memorial(data_dir):
    import yaml
    from PIL import Image

    folder = need(data_dir / "stacks" / "memorial")
    meta = yaml.safe_load((folder / "stack.yaml").read_text())
    frames = np.stack([np.asarray(Image.open(folder / f).convert("RGB")) for f in meta["images"]])
    times = np.asarray(meta["exposure_times"], dtype=np.float64)
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).unsqueeze(0).float() / 255.0
    return frames, times, x, torch.from_numpy(times).unsqueeze(0)


@pytest.fixture(scope="module")
def memorial_preset_lut(memorial):
    """The ``robertson_opencv`` preset run once on the memorial stack: (3 RGB, 256) float64."""
    import yaml

    from torchhdr.pipeline.config import CONFIG_DIR

    preset = yaml.safe_load((CONFIG_DIR / "ops" / "calibration" / "robertson_opencv.yaml").read_text())
    assert preset["op"] == "calibration.robertson"
    _, _, x, t = memorial
    return build_op(preset["op"], preset["args"])(x, t)[0].double().numpy()


def test_opencv_preset_reproduces_reference_csv_on_memorial(data_dir, memorial_preset_lut):
    """OpenCV's test data: robertson.csv (256 x 3, '; '-separated, BGR) from createCalibrateRobertson() on the
    memorial stack. Relative error |ours - ref| / ref over levels 20..254 (below 20 some channels hold few or no
    pixels and OpenCV's curve is 0 there; 255 collects saturated pixels)."""
    ref = np.loadtxt(need(data_dir / "reference" / "opencv" / "robertson.csv"), delimiter=";", usecols=(0, 1, 2))
    ours = memorial_preset_lut[::-1].T  # (256, 3 BGR)
    rel = np.abs(ours - ref)[20:255] / ref[20:255]
    assert np.median(rel) <= 0.01, f"median relative error {np.median(rel):.4%}"  # measured 0.22%
    assert np.percentile(rel, 90) <= 0.02, f"90th percentile {np.percentile(rel, 90):.4%}"


@pytest.mark.slow
def test_matches_cv2_on_memorial(memorial, memorial_preset_lut):
    cv2 = pytest.importorskip("cv2")
    frames, times, _, _ = memorial
    bgr = [np.ascontiguousarray(f[..., ::-1]) for f in frames]
    cv = cv2.createCalibrateRobertson(30, 0.01).process(bgr, times.astype(np.float32))[:, 0, ::-1].T  # (3, 256) RGB
    ours = memorial_preset_lut
    seen = cv > 0
    np.testing.assert_array_equal(ours > 0, seen)
    rel = np.abs(ours - cv)[seen] / cv[seen]
    mid = np.abs(ours - cv)[:, 20:255] / cv[:, 20:255]
    # float32 (OpenCV) vs float64; the largest differences sit at sparsely populated dark levels
    assert np.median(rel) < 1e-4 and mid.max() < 2e-3 and rel.max() < 1e-2, (np.median(rel), mid.max(), rel.max())


# ---------------------------------------------------------------- exactness and ground truth


@pytest.mark.parametrize("weights", ["gaussian", "hat"])
def test_equals_plain_iteration(weights):
    x, t, _ = _stack(seed=3, frames=3)
    z_idx = (x[0, :, 1].double() * 255).round().long().reshape(3, -1).numpy()
    w = robertson_level_weights(256, weights=weights).numpy()
    ref = _reference_robertson(z_idx, t[0].double().numpy(), w, iters=7)
    ours = calibrate_robertson(x.double(), t.double(), max_iter=7, threshold=0.0, weights=weights, finalize=False)
    np.testing.assert_allclose(ours[0, 1].numpy(), ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("weights", ["gaussian", "hat"])
def test_recovers_known_gamma_response(weights, device, dtype):
    x, t, truth = _stack(seed=1, dtype=dtype, device=device)  # 5 frames, 1 stop apart
    lut = calibrate_robertson(x, t, weights=weights)
    assert lut.shape == (1, 3, 256) and lut.dtype == dtype and lut.device.type == device.type
    rmse = inverse_crf_rmse(lut.double(), truth.double()).item()
    assert rmse <= 0.02, f"inverse-CRF RMSE {rmse:.4f}"  # measured 0.004 (gaussian), 0.009 (hat)


def test_output_monotone_positive_normalised(device):
    x, t, _ = _stack(seed=2, frames=3, noise=(0.02, 0.005), dtype=torch.float64, device=device)
    raw = calibrate_robertson(x, t, finalize=False)
    lut = calibrate_robertson(x, t)
    assert bool((lut > 0).all()) and bool((lut.diff(dim=-1) >= 0).all())
    torch.testing.assert_close(lut[..., 128], torch.ones_like(lut[..., 128]), atol=1e-12, rtol=0)
    torch.testing.assert_close(raw[..., 128], torch.ones_like(raw[..., 128]), atol=1e-12, rtol=0)
    assert not torch.allclose(raw, lut)  # the raw curve has holes (0) and its saturated level jumps


def test_early_stopping_and_iteration_count():
    x, t, _ = _stack(seed=0, frames=3)
    a = calibrate_robertson(x, t, max_iter=200, threshold=1e9, finalize=False)  # stops after 1 iteration
    b = calibrate_robertson(x, t, max_iter=1, threshold=0.0, finalize=False)
    torch.testing.assert_close(a, b, atol=0, rtol=0)
    c = calibrate_robertson(x, t, max_iter=5, threshold=0.0, finalize=False)
    assert not torch.allclose(b, c)


# ---------------------------------------------------------------- stacks that never observe the mid level


def _without_mid(x: torch.Tensor, c: int | None = None) -> torch.Tensor:
    """Move every pixel at level 128 (of channel c, or all channels) to 127 or 129 (checkerboard of the pixel)."""
    lev = (x.double() * 255).round()
    h, w = x.shape[-2:]
    ar_h, ar_w = torch.arange(h, device=x.device), torch.arange(w, device=x.device)
    alt = ((ar_h[:, None] + ar_w[None, :]) % 2 * 2 - 1).to(lev)  # -1 / +1
    moved = torch.where(lev == 128, 128 + alt, lev)
    if c is not None:
        moved = torch.where(torch.arange(x.shape[2], device=x.device).reshape(1, 1, -1, 1, 1) == c, moved, lev)
    assert not bool((moved == 128).all())
    return (moved / 255).to(x.dtype)


def _geo_mid(g: torch.Tensor, observed: np.ndarray) -> float:
    """g at 128 by log-linear interpolation between the nearest observed levels (one channel, numpy)."""
    lev = np.flatnonzero(observed)
    lo, hi = lev[lev <= 128].max(), lev[lev >= 128].min()
    a = (128 - lo) / (hi - lo) if hi > lo else 0.0
    return float(np.exp((1 - a) * np.log(g[lo]) + a * np.log(g[hi])))


@pytest.mark.parametrize("finalize", [True, False])
def test_missing_mid_level_does_not_affect_other_stacks(finalize, dtype, device):
    x1, t1, truth = _stack(seed=0, frames=5, dtype=dtype, device=device)
    x2, _, _ = _stack(seed=4, frames=5, dtype=dtype, device=device)
    odd = _without_mid(x2)
    assert not bool(((odd * 255).round() == 128).any())
    x = torch.cat([x1, odd, x1.flip(-1)])
    t = torch.cat([t1, t1 * 2.0, t1 * 0.5])
    both = calibrate_robertson(x, t, finalize=finalize)
    tol = 1e-12 if dtype == torch.float64 else 1e-6
    for b in range(3):  # every stack as if it were alone (the odd one no longer makes the batch raise)
        alone = calibrate_robertson(x[b : b + 1], t[b : b + 1], finalize=finalize)
        torch.testing.assert_close(both[b : b + 1], alone, atol=tol, rtol=tol)
    # stacks that do observe 128: exactly normalised there, as before
    torch.testing.assert_close(both[[0, 2], :, 128], torch.ones_like(both[[0, 2], :, 128]), atol=0, rtol=0)
    if finalize:
        g = both[1].double()
        assert bool(torch.isfinite(g).all()) and bool((g > 0).all()) and bool((g.diff(dim=-1) >= 0).all())
        torch.testing.assert_close(g[:, 128], torch.ones_like(g[:, 128]), atol=1e-12, rtol=0)  # filled gap is 1
        rmse = inverse_crf_rmse(both[1:2].double(), truth.double()).item()
        assert rmse <= 0.02, f"inverse-CRF RMSE {rmse:.4f} without the mid level"  # measured 0.0077 (0.0075 with it)
        assert both.device.type == device.type and both.dtype == dtype


@pytest.mark.parametrize("weights", ["gaussian", "hat"])
def test_missing_mid_level_gauge_only_scales_the_plain_iteration(weights):
    """Without level 128 the curve is the plain iteration of eq. 3.18 / 3.19 (any gauge: here g(100) = 1),
    rescaled so that its log-linear interpolation at 128 between the nearest observed levels is 1."""
    x, t, _ = _stack(seed=3, frames=3, dtype=torch.float64)
    odd = _without_mid(x)
    z_idx = (odd[0, :, 1] * 255).round().long().reshape(3, -1).numpy()
    w = robertson_level_weights(256, weights=weights).numpy()
    n_lev, iters = 256, 7
    g = np.arange(n_lev) / 128
    card = np.bincount(z_idx.ravel(), minlength=n_lev)
    tt = t[0].double().numpy()
    for _ in range(iters):
        den = (w[z_idx] * tt[:, None] ** 2).sum(0)
        e = np.where(den > 0, (w[z_idx] * tt[:, None] * g[z_idx]).sum(0) / np.where(den > 0, den, 1), 0)
        num = np.bincount(z_idx.ravel(), weights=(tt[:, None] * e[None]).ravel(), minlength=n_lev)
        g = np.where(card > 0, num / np.maximum(card, 1), 0)
        g = g / g[100]
    g = g / _geo_mid(g, (card > 0) & (w > 0))
    ours = calibrate_robertson(odd, t.double(), max_iter=iters, threshold=0.0, weights=weights, finalize=False)
    assert float(ours[0, 1, 128]) == 0.0  # the raw curve is 0 at the unobserved level
    np.testing.assert_allclose(ours[0, 1].numpy(), g, rtol=1e-9, atol=1e-12)


def test_missing_mid_level_in_one_channel_and_uninformative_channel():
    x, t, _ = _stack(seed=5, frames=5, dtype=torch.float64)
    ref = calibrate_robertson(x, t)
    odd = _without_mid(x, c=0)
    lut = calibrate_robertson(odd, t)
    torch.testing.assert_close(lut[:, 1:], ref[:, 1:], atol=0, rtol=0)  # the other channels are untouched
    assert bool(torch.isfinite(lut).all()) and bool((lut.diff(dim=-1) >= 0).all())
    # a channel that only holds the clipping levels (weight 0) says nothing about g: a typed error naming it
    dead = x.clone()
    dead[:, :, 2] = (dead[:, :, 2] > 0.5).to(dead)
    with pytest.raises(ValueRangeError, match=r"\(stack, channel\) \[\(0, 2\)\]"):
        calibrate_robertson(dead, t)


# ---------------------------------------------------------------- batching, module, inputs


def test_batched_equals_per_stack(dtype):
    x1, t1, _ = _stack(seed=0, frames=3, dtype=dtype)
    x2, _, _ = _stack(seed=4, frames=3, dtype=dtype)
    x = torch.cat([x1, x2])
    t = torch.cat([t1, t1 * 3.0])
    tol = 1e-10 if dtype == torch.float64 else 1e-5
    for kw in ({}, {"threshold": 0.0, "max_iter": 12, "weights": "hat", "finalize": False}, {"threshold": 0.5}):
        both = calibrate_robertson(x, t, **kw)
        for b in range(2):
            single = calibrate_robertson(x[b : b + 1], t[b : b + 1], **kw)
            torch.testing.assert_close(both[b : b + 1], single, atol=tol, rtol=tol)
        assert not torch.allclose(both[0], both[1])


def test_empty_batch():
    assert calibrate_robertson(torch.zeros(0, 3, 3, 8, 8), torch.ones(0, 3)).shape == (0, 3, 256)


def test_module_equals_function_and_registry():
    x, t, _ = _stack(seed=0, frames=3)
    cfg = {"max_iter": 7, "threshold": 0.05, "levels": 128, "weights": "hat", "finalize": False}
    op = CalibrateRobertson(**cfg)
    assert op.get_config() == cfg
    torch.testing.assert_close(op(x, t), calibrate_robertson(x, t, **cfg), atol=0, rtol=0)
    kw = [k for k, p in inspect.signature(calibrate_robertson).parameters.items() if p.kind == p.KEYWORD_ONLY]
    assert list(op.get_config()) == kw
    spec = get_op("calibration.robertson")
    assert spec.cls is CalibrateRobertson and spec.function is calibrate_robertson
    assert spec.inputs == ("images", "exposure") and spec.outputs == ("response",)
    built = build_op("calibration.robertson", {"threshold": 0})
    assert built.get_config()["threshold"] == 0.0 and "weights='gaussian'" in built.extra_repr()
    with pytest.raises(ConfigError, match="weights: expected one of"):
        CalibrateRobertson(weights="gauss")
    with pytest.raises(ConfigError, match="max_iter"):
        CalibrateRobertson(max_iter=0)
    with pytest.raises(ConfigError, match="threshold"):
        CalibrateRobertson(threshold=-1.0)
    with pytest.raises(ConfigError, match="finalize: expected a bool"):
        CalibrateRobertson(finalize=1)


def test_inputs_not_modified():
    x, t, _ = _stack(seed=0, frames=3)
    x0, t0 = x.clone(), t.clone()
    calibrate_robertson(x, t)
    assert torch.equal(x, x0) and torch.equal(t, t0)


def test_bad_inputs():
    x, t, _ = _stack(seed=0, frames=3)
    with pytest.raises(ShapeError, match=r"at least 2 exposures \(N >= 2\)"):
        calibrate_robertson(x[:, :1], t[:, :1])
    with pytest.raises(ShapeError, match=r"5-D tensor \(B, N, C, H, W\)"):
        calibrate_robertson(x[0], t)
    with pytest.raises(DTypeError, match="floating-point"):
        calibrate_robertson((x * 255).to(torch.int16), t)
    nan = x.clone()
    nan[0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueRangeError, match="NaN"):
        calibrate_robertson(nan, t)
    with pytest.raises(ValueRangeError, match="<= 1"):
        calibrate_robertson(x * 2.0, t)
    with pytest.raises(ExposureError, match="distinct"):
        calibrate_robertson(x, torch.tensor([[1.0, 1.0, 4.0]]))
    with pytest.raises(ExposureError, match="> 0"):
        calibrate_robertson(x, torch.tensor([[0.25, 0.0, 4.0]]))
    with pytest.raises(ExposureError, match=r"expected shape \(B, N\) = \(1, 3\)"):
        calibrate_robertson(x, torch.tensor([0.25, 1.0, 4.0]))
    with pytest.raises(ConfigError, match="levels"):
        calibrate_robertson(x, t, levels=2)
    # a stack without the mid level is not an error any more (see the tests of the mid-level gauge above)
    flat = calibrate_robertson(torch.full((1, 2, 1, 4, 4), 0.1), torch.tensor([[1.0, 2.0]]))
    assert bool(torch.isfinite(flat).all()) and bool((flat.diff(dim=-1) >= 0).all())
