"""The general merge path: every weighting with every estimator, shared weights, clip modes, noise, Robertson."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchhdr.core.errors import ConfigError, ShapeError
from torchhdr.merge import (
    MERGE_WEIGHTS,
    NOISE_WEIGHTS,
    FrameWeights,
    MergeRobertson,
    _engine,
    frame_weights,
    merge_debevec,
    merge_linear,
    merge_robertson,
    weights_hat,
)
from torchhdr.metrics import psnr_l
from torchhdr.testing import synthetic_stack

from ._synth import gamma_lut, log_uniform, make_stack
from .conftest import to_torch_stack
from .test_engine import random_stack

MERGES = {"debevec": merge_debevec, "linear": merge_linear, "robertson": merge_robertson}
NOISE = {"gain": 1e-4, "read": 1e-3}


def _kw(weights):
    return {"noise": NOISE} if weights in NOISE_WEIGHTS else {}


@pytest.mark.parametrize("kind", MERGES)
@pytest.mark.parametrize("weights", MERGE_WEIGHTS)
def test_every_weighting_recovers_noiseless_radiance(kind, weights, device):
    """Unquantised, noiseless stack through a known response: every estimator with every weighting returns the
    radiance up to LUT interpolation (the error of interpolating z^2.2 linearly between 4096 levels, largest for the darkest values a weighting
    uses; measured max relative error 1.1e-4 over all cases). Shared weights
    need clip_mode="any" for that (with "channel" they average a clipped channel's values in, as OpenCV does)."""
    gen = torch.Generator().manual_seed(11)
    truth = log_uniform((1, 3, 8, 8), 1e-4, 0.8, gen).to(device)
    times = torch.tensor([[1.0, 4.0, 16.0, 64.0]], dtype=torch.float64, device=device)
    images = make_stack(truth, times, quantize=False)
    lut = gamma_lut(4096, 2.2, device=device)
    for mode, clip in (("channel", "channel"), ("channel", "any"), ("mean", "any"), ("luminance", "any")):
        rad, valid = MERGES[kind](images, times, lut, weights=weights, weight_mode=mode, clip_mode=clip,
                                  **_kw(weights))
        assert bool(valid.all()), (weights, mode)
        rel = float(((rad - truth).abs() / truth).max())
        assert rel < 2e-4, (weights, mode, rel)


@pytest.mark.parametrize("estimator", ["log", "linear"])
@pytest.mark.parametrize("weights", ["hat", "opencv"])
@pytest.mark.parametrize("weight_mode", ["channel", "mean"])
def test_general_path_equals_fast_path(estimator, weights, weight_mode, dtype, device):
    images, exposure, lut = random_stack(dtype=dtype, device=device, lo=0.0, hi=1.0)
    images[:, :, :, 0, 0] = 1.0  # all saturated
    images[:, :, 1, 1, 1] = 0.0  # one channel black everywhere
    images = (images * 255).round() / 255
    mask = torch.rand(2, 3, 1, 5, 7, generator=torch.Generator().manual_seed(4)) > 0.2
    mask = mask.to(device)
    for m in (None, mask):
        fast = _engine.weighted_merge(images, exposure, lut.expand(2, 3, -1), weights=weights, mask=m,
                                      weight_mode=weight_mode, log_domain=estimator == "log")
        gen, valid, _ = _engine.general_merge(images, exposure, lut.expand(2, 3, -1), weights=weights, mask=m,
                                              weight_mode=weight_mode, clip_mode="channel", estimator=estimator,
                                              noise=None)
        tol = 1e-12 if dtype == torch.float64 else 2e-6
        torch.testing.assert_close(gen, fast[0], rtol=tol, atol=0)
        assert torch.equal(valid, fast[1])


def test_robertson_estimator_formula():
    """sum w t g / sum w t^2 for a value weighting (hat); Robertson's own t^2-scaled weights are not scaled twice;
    frame_weights reports the t^2-scaled weights the estimator uses."""
    from torchhdr.merge import response_at, weights_robertson

    images, exposure, lut = random_stack(b=1, n=3, h=3, w=4)
    lin, _ = response_at(lut, images)
    t = exposure[:, :, None, None, None]
    for name, w in (("hat", weights_hat(images)), ("robertson", weights_robertson(images))):
        expected = (w * t * lin).sum(1) / (w * t * t).sum(1)
        rad, _ = merge_robertson(images, exposure, lut, weights=name)
        torch.testing.assert_close(rad, expected)
        fw = frame_weights(images, exposure, lut, weights=name, estimator="robertson")
        torch.testing.assert_close(fw, w * t * t / (w * t * t).sum(1, keepdim=True))
    rad_r, _ = merge_robertson(images, exposure, lut)
    rad_l, _ = merge_linear(images, exposure, lut, weights="robertson")
    torch.testing.assert_close(rad_r, rad_l)


@pytest.mark.parametrize("subset", ["all16", "long3"])
def test_robertson_matches_cv2_merge_robertson_on_memorial(memorial, subset):
    """Defaults reproduce cv2.MergeRobertson given OpenCV's response (same weights table, per channel).

    Compared where every channel has a frame with 0 < Z < 255 (exactly where ``valid`` is True); measured max
    relative error 4.2e-7 (all16, every pixel compared) and 3.5e-7 (long3, 34,456 pixels clipped in some channel in
    every frame, where OpenCV returns 0 and we fall back and flag)."""
    cv2 = pytest.importorskip("cv2")
    frames, times, response = memorial
    if subset == "long3":
        frames, times = frames[:3], times[:3]
    ref_bgr = cv2.createMergeRobertson().process(frames, times, response.reshape(256, 1, 3).copy())
    ref = torch.from_numpy(np.ascontiguousarray(ref_bgr[..., ::-1])).permute(2, 0, 1).unsqueeze(0)
    images = to_torch_stack(frames)
    lut = torch.from_numpy(np.ascontiguousarray(response[:, ::-1].T))
    rad, valid = merge_robertson(images, torch.from_numpy(times)[None], lut)
    u8 = np.stack(frames)
    unclipped = torch.from_numpy(((u8 > 0) & (u8 < 255)).any(axis=0).all(axis=-1))
    assert torch.equal(valid[0, 0], unclipped)
    rel = ((rad - ref).abs() / ref.abs())[0].permute(1, 2, 0)[unclipped]
    assert float(rel.max()) <= 1e-5, float(rel.max())
    assert bool(torch.isfinite(rad).all()) and (subset == "all16") == bool(unclipped.all())


def _hue_stack():
    """A saturated orange pixel: red clips in the long frame, green and blue do not; linear camera, no noise."""
    colour = torch.tensor([0.9, 0.3, 0.1], dtype=torch.float64)
    e = 0.8  # the long frame sees 0.8 * colour * 2 = (1.44 -> clipped, 0.48, 0.16)
    times = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    x = e * colour.view(1, 1, 3, 1, 1) * times.view(1, 2, 1, 1, 1)
    images = x.clamp(0, 1)
    lut = torch.linspace(0, 1, 256, dtype=torch.float64).expand(3, 256)
    return images, times, lut, e * colour


@pytest.mark.parametrize("kind", MERGES)
@pytest.mark.parametrize("weights", ["hat", "opencv", "gaussian", "mitsunaga_nayar", "kirk_andersen", "madden"])
def test_single_channel_clipping_no_hue_shift_with_clip_mode_any(kind, weights):
    """OpenCV's shared weights average the clipped red value into the estimate (hue shifts towards yellow);
    clip_mode="any" drops the clipped frame for all channels of the pixel and returns the true colour."""
    images, times, lut, truth = _hue_stack()
    shifted, _ = MERGES[kind](images, times, lut, weights=weights, weight_mode="mean")
    hue_shift = float(shifted[0, 0, 0, 0] / shifted[0, 1, 0, 0]) / 3.0  # true R / G = 3
    if weights != "madden":  # (winner-take-all in mean mode already picks the frame usable in all channels)
        assert hue_shift < 0.97, hue_shift
    for mode in ("channel", "mean", "luminance"):
        rad, valid = MERGES[kind](images, times, lut, weights=weights, weight_mode=mode, clip_mode="any")
        torch.testing.assert_close(rad[0, :, 0, 0], truth, rtol=1e-6, atol=0)
        assert bool(valid.all())


def test_clip_mode_any_keeps_per_channel_fallback_when_every_frame_clips_somewhere():
    """Every frame has some clipped channel: clip_mode="any" cannot drop frames and falls back to per-channel
    clipping, which still estimates each channel from its own unclipped frames."""
    lut = torch.linspace(0, 1, 256, dtype=torch.float64).expand(3, 256)
    times = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    images = torch.tensor([[0.0, 0.2, 0.4], [0.6, 0.4, 1.0]], dtype=torch.float64).view(1, 2, 3, 1, 1)
    rad, valid = merge_linear(images, times, lut, clip_mode="any")
    ref, valid_ref = merge_linear(images, times, lut)
    torch.testing.assert_close(rad, ref)
    assert bool(valid.all()) and bool(valid_ref.all())
    torch.testing.assert_close(rad[0, :, 0, 0], torch.tensor([0.3, 0.2, 0.4], dtype=torch.float64))


def test_luminance_mode_shares_weights_evaluated_on_luminance():
    images, exposure, lut = random_stack(b=1, n=3, h=2, w=3)
    w = frame_weights(images, exposure, lut, weight_mode="luminance")
    assert w.shape == (1, 3, 1, 2, 3)
    y = (images * torch.tensor([0.2126, 0.7152, 0.0722], dtype=torch.float64).view(1, 1, 3, 1, 1)).sum(2, True)
    hat = weights_hat(y)
    torch.testing.assert_close(w, hat / hat.sum(1, keepdim=True))
    wc = frame_weights(images, exposure, lut)
    assert wc.shape == (1, 3, 3, 2, 3)
    torch.testing.assert_close(wc.sum(1), torch.ones(1, 3, 2, 3, dtype=torch.float64))


@pytest.mark.parametrize("weights", ["gaussian", "kirk_andersen", "granados", "madden", "tocci"])
@pytest.mark.parametrize("weight_mode", ["channel", "luminance"])
def test_masks_exclude_frames_general(weights, weight_mode):
    images, exposure, lut = random_stack(b=2, n=3, h=4, w=6)
    mask = torch.ones(2, 3, 1, 4, 6, dtype=torch.bool)
    mask[:, 2, :, :2] = False
    images[:, 2, :, :2] = 0.999  # garbage in the masked frame
    kw = _kw(weights)
    rad, valid = merge_linear(images, exposure, lut, mask, weights=weights, weight_mode=weight_mode, **kw)
    rad_drop, _ = merge_linear(images[:, :2], exposure[:, :2], lut, weights=weights, weight_mode=weight_mode, **kw)
    torch.testing.assert_close(rad[:, :, :2], rad_drop[:, :, :2])
    mask[:, :, :, 3, 5] = False
    _, valid = merge_linear(images, exposure, lut, mask, weights=weights, weight_mode=weight_mode, **kw)
    assert not bool(valid[:, 0, 3, 5].any()) and int((~valid).sum()) == 2
    w = frame_weights(images, exposure, lut, mask, weights=weights, weight_mode=weight_mode, **kw)
    assert float(w[:, 2, :, :2].abs().max()) == 0.0 and float(w[:, :, :, 3, 5].abs().max()) == 0.0


@pytest.mark.parametrize("kind", MERGES)
@pytest.mark.parametrize("weights", ["tocci", "granados", "mann_picard"])
@pytest.mark.parametrize("weight_mode", ["channel", "luminance"])
def test_all_saturated_black_and_single_channel_fall_back(kind, weights, weight_mode, device):
    images, exposure, lut = random_stack(b=2, n=4, h=3, w=4, device=device)
    exposure = torch.tensor([[0.5, 0.01, 2.0, 0.1], [3.0, 0.2, 0.05, 1.0]], dtype=torch.float64, device=device)
    images[:, :, :, 0, 0] = 1.0
    images[:, :, :, 1, 1] = 0.0
    images[:, :, 0, 2, 3] = 1.0  # red clipped in every frame
    rad, valid = MERGES[kind](images, exposure, lut, weights=weights, weight_mode=weight_mode, **_kw(weights))
    t_min, t_max = exposure.min(dim=1).values, exposure.max(dim=1).values
    for bi in range(2):
        torch.testing.assert_close(rad[bi, :, 0, 0], lut[:, -1] / t_min[bi])
        torch.testing.assert_close(rad[bi, :, 1, 1], lut[:, 0] / t_max[bi])
        torch.testing.assert_close(rad[bi, 0, 2, 3], lut[0, -1] / t_min[bi])
    expect = torch.ones_like(valid)
    expect[:, :, 0, 0] = expect[:, :, 1, 1] = expect[:, :, 2, 3] = False
    assert torch.equal(valid, expect)
    assert bool(torch.isfinite(rad).all()) and bool((rad >= 0).all())


def test_granados_beats_hat_at_high_noise():
    """Poisson-Gaussian noise (shot 0.06, read 0.006), 5 frames 1 stop apart, true noise parameters: the
    noise-optimal weights have a lower error than the hat. Measured (64x96, seed 1000): hat 44.85 dB, granados
    46.97 dB with the weights at the observed signal (iterations=0) and 47.14 dB iterated at the estimate (3);
    scripts/eval_weights.py gives the full table."""
    s = synthetic_stack(height=64, width=96, frames=5, stops=1.0, noise=(0.06, 0.006), generator=1000,
                        dtype=torch.float64)
    noise = {"gain": 0.06**2, "read": 0.006}
    hat, v1 = merge_linear(s.images, s.exposure, s.inverse_response)
    gra, v2 = merge_linear(s.images, s.exposure, s.inverse_response, weights="granados", noise=noise)
    gra0, v3 = merge_linear(s.images, s.exposure, s.inverse_response, weights="granados", noise=noise, iterations=0)
    ok = v1 & v2 & v3
    p_hat, p_gra, p_gra0 = (float(psnr_l(x, s.radiance, ok)) for x in (hat, gra, gra0))
    assert p_gra > p_hat + 1.0, (p_gra, p_hat)
    assert p_gra > p_gra0 + 0.1, (p_gra, p_gra0)  # weights at the expected, not the noisy, signal


def test_granados_pixel_gain_flat_field_corrects():
    """Frames rendered with a per-pixel gain a (vignetting): the merge with pixel_gain returns E = g / (a t)."""
    gen = torch.Generator().manual_seed(2)
    truth = log_uniform((1, 3, 6, 6), 1e-3, 0.5, gen)
    a = (0.5 + 0.5 * torch.rand(1, 1, 6, 6, generator=gen, dtype=torch.float64))
    times = torch.tensor([[1.0, 2.0, 4.0]], dtype=torch.float64)
    lut = gamma_lut(4096, 2.2)
    images = make_stack(truth * a, times, quantize=False)
    noise = {"gain": 1e-3, "read": 1e-3, "pixel_gain": a}
    rad, valid = merge_linear(images, times, lut, weights="granados", noise=noise)
    assert bool(valid.all())
    torch.testing.assert_close(rad, truth, rtol=5e-5, atol=0)
    with pytest.raises(ShapeError, match="pixel_gain: expected"):
        merge_linear(images, times, lut, weights="granados", noise={**noise, "pixel_gain": a[..., :5]})


def test_gradcheck_general_path():
    images = torch.tensor([0.13, 0.27, 0.36, 0.44, 0.58, 0.66, 0.73, 0.87, 0.31, 0.62, 0.09, 0.93],
                          dtype=torch.float64).view(1, 2, 3, 2, 1).requires_grad_(True)
    lut = (torch.linspace(0.05, 1, 6, dtype=torch.float64) ** 2).expand(3, 6).clone().requires_grad_(True)
    exposure = torch.tensor([[0.5, 2.0]], dtype=torch.float64)
    for weights, mode in (("gaussian", "luminance"), ("granados", "channel")):
        def fn(z, g, weights=weights, mode=mode):
            return merge_robertson(z, exposure, g, weights=weights, weight_mode=mode, **_kw(weights))[0]

        assert torch.autograd.gradcheck(fn, (images, lut), eps=1e-6, atol=1e-7)


def test_block_seams_general(monkeypatch):
    images, exposure, lut = random_stack(b=2, n=3, h=9, w=5)
    images[:, :, :, 4, 2] = 1.0
    ref = merge_linear(images, exposure, lut, weights="tocci", weight_mode="luminance")
    monkeypatch.setattr(_engine, "_CPU_BLOCK", 2 * 3 * 3 * 5 * 2)
    out = merge_linear(images, exposure, lut, weights="tocci", weight_mode="luminance")
    torch.testing.assert_close(out[0], ref[0], rtol=0, atol=0)
    assert torch.equal(out[1], ref[1])


def test_modules_equal_functions_and_registered(device):
    from torchhdr.pipeline import get_op

    images, exposure, lut = random_stack(device=device)
    op = MergeRobertson(weights="kirk_andersen", weight_mode="luminance", noise=NOISE)
    assert op.get_config() == {"weights": "kirk_andersen", "weight_mode": "luminance", "clip_mode": "channel",
                               "noise": NOISE, "iterations": 3}
    out_m = op(images, exposure, lut)
    out_f = merge_robertson(images, exposure, lut, weights="kirk_andersen", weight_mode="luminance", noise=NOISE)
    torch.testing.assert_close(out_m[0], out_f[0], rtol=0, atol=0)
    fw = FrameWeights(weights="madden", clip_mode="any")
    torch.testing.assert_close(fw(images, exposure, lut),
                               frame_weights(images, exposure, lut, weights="madden", clip_mode="any"))
    spec = get_op("merge.robertson")
    assert spec.outputs == ("radiance", "mask") and spec.function is merge_robertson
    spec_w = get_op("merge.weights")
    assert spec_w.outputs == ("weights",) and spec_w.function is frame_weights
    assert spec_w.optional_inputs == ("mask",)


def test_bad_arguments_raise_typed_errors():
    images, exposure, lut = random_stack(b=1, n=3, h=2, w=2)
    with pytest.raises(ConfigError, match="weights='granados' needs noise parameters"):
        merge_linear(images, exposure, lut, weights="granados")
    with pytest.raises(ConfigError, match="weights='granados' needs noise parameters"):
        MergeRobertson(weights="granados")
    with pytest.raises(ConfigError, match="clip_mode: expected one of 'channel', 'any'"):
        merge_debevec(images, exposure, lut, clip_mode="all")
    with pytest.raises(ConfigError, match="iterations: expected an int >= 0"):
        merge_robertson(images, exposure, lut, iterations=-1)
    with pytest.raises(ConfigError, match="noise: unknown key"):
        merge_linear(images, exposure, lut, weights="tsin", noise={"gain": 1, "read": 1, "iso": 100})
    with pytest.raises(ConfigError, match="estimator: expected one of"):
        frame_weights(images, exposure, lut, estimator="median")
    with pytest.raises(ConfigError, match="weight_mode: expected one of 'channel', 'mean', 'luminance'"):
        FrameWeights(weight_mode="max")
