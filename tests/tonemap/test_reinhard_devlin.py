"""tonemap_reinhard2005 (Reinhard & Devlin 2005): the paper's equations, parity with cv2.createTonemapReinhard on
real HDR images, the preset, black pixels, gradients. The properties every tone mapper shares (range, finite
output for extreme inputs, monotone in luminance, scale invariance, typed errors) are in test_operators.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchhdr.tonemap import TonemapReinhard2005, reinhard2005_contrast, tonemap_reinhard2005

from .test_drago import EXR, _exr


def reference(x: np.ndarray, f: float = 0.0, m: float | None = None, a: float = 1.0, c: float = 0.0,
              delta: float = 1e-6) -> np.ndarray:
    """The paper variant written out for one float64 (3, H, W) image: eqs. 1-7, then the min-max stretch."""
    lum = 0.2126 * x[0] + 0.7152 * x[1] + 0.0722 * x[2]
    peak = lum.max()
    x, lum = x / peak, lum / peak
    ll = np.log(lum + delta)
    if m is None:
        k = (ll.max() - ll.mean()) / (ll.max() - ll.min())
        m = 0.3 + 0.7 * k**1.4
    local = c * x + (1 - c) * lum[None]
    glob = c * x.mean(axis=(1, 2), keepdims=True) + (1 - c) * lum.mean()
    adapt = a * local + (1 - a) * glob
    v = x / (x + (np.exp(-f) * adapt) ** m)
    return (v - v.min()) / (v.max() - v.min())


@pytest.mark.parametrize("kw", [{}, {"f": 1.5, "a": 0.6, "c": 0.3}, {"f": -3.0, "a": 0.0, "c": 1.0},
                                {"m": 0.45, "a": 0.8}])
def test_paper_variant_is_the_published_operator(generator, kw):
    scale = torch.tensor([1.0, 500.0], dtype=torch.float64).view(2, 1, 1, 1)
    x = torch.rand(2, 3, 9, 11, generator=generator, dtype=torch.float64).pow(3) * scale + 1e-4
    args = {"intensity": kw.get("f", 0.0), "contrast": kw.get("m"), "light_adapt": kw.get("a", 1.0),
            "color_adapt": kw.get("c", 0.0)}
    out = tonemap_reinhard2005(x, gamma=None, **args)
    for i in range(2):
        want = reference(x[i].numpy(), **kw)
        np.testing.assert_allclose(out[i].numpy(), want, rtol=0, atol=1e-12)


def test_contrast_from_the_key():
    """m = 0.3 + 0.7 k^1.4: a dark-keyed image (log-average near the minimum) gets a high contrast, a light-keyed
    one a low contrast, a constant one 0.3."""
    dark = torch.tensor([1e-4, 1e-4, 1e-4, 1.0]).log().view(1, 1, 1, 4)
    light = torch.tensor([1e-4, 1.0, 1.0, 1.0]).log().view(1, 1, 1, 4)
    flat = torch.zeros(1, 1, 1, 4)
    m = reinhard2005_contrast(torch.cat([dark, light, flat]))
    torch.testing.assert_close(m, torch.tensor([0.3 + 0.7 * 0.75**1.4, 0.3 + 0.7 * 0.25**1.4, 0.3]))


@pytest.mark.parametrize("name", EXR)
def test_opencv_parity_on_real_hdr_images(data_dir, name):
    """cv2.createTonemapReinhard (float32 BGR, a fresh object per call: OpenCV 5.1 replaces its stored intensity f'
    by exp(-f') on every process) vs the ``opencv`` variant: within 2e-6 on every pixel; where OpenCV gives NaN (black
    pixels, which we map to 0) its final stretch skips them, so there within 1e-3 (0.26 / 255)."""
    cv2 = pytest.importorskip("cv2")
    x = _exr(data_dir, name)
    bgr = np.ascontiguousarray(x.permute(1, 2, 0).numpy()[..., ::-1])
    for gamma, f, a, c in ((1.0, 0.0, 1.0, 0.0), (2.2, 1.5, 0.7, 0.3), (1.0, -2.0, 0.0, 1.0)):
        ref = cv2.createTonemapReinhard(gamma, f, a, c).process(bgr)[..., ::-1]
        ours = tonemap_reinhard2005(x[None], variant="opencv", gamma=gamma, intensity=f, light_adapt=a,
                                    color_adapt=c)[0].permute(1, 2, 0).numpy()
        fin = np.isfinite(ref)
        assert fin.mean() > 0.99
        err = np.abs(ref[fin] - ours[fin])
        assert err.max() <= (2e-6 if fin.all() else 1e-3), (name, gamma, f, a, c, err.max())
        assert np.all(ours[~fin] == 0)


def test_opencv_preset_builds_the_parity_variant(data_dir):
    import yaml

    from torchhdr.pipeline import build_op
    from torchhdr.pipeline.config import CONFIG_DIR

    preset = yaml.safe_load((CONFIG_DIR / "ops" / "tonemap" / "reinhard2005_opencv.yaml").read_text())
    op = build_op(preset["op"], preset["args"])
    assert isinstance(op, TonemapReinhard2005)
    x = _exr(data_dir, EXR[0])[None]
    torch.testing.assert_close(op(x), tonemap_reinhard2005(x, variant="opencv", gamma=1.0), rtol=0, atol=0)


@pytest.mark.parametrize("variant", ["paper", "opencv"])
def test_black_pixels_map_to_zero_and_black_images_stay_black(variant):
    x = torch.rand(1, 3, 6, 7, generator=torch.Generator().manual_seed(3)) * 10 + 0.5
    x[..., 2, 3] = 0.0
    out = tonemap_reinhard2005(x, variant=variant, gamma=None)
    assert bool(torch.isfinite(out).all()) and torch.equal(out[..., 2, 3], torch.zeros(1, 3))
    assert torch.equal(tonemap_reinhard2005(torch.zeros(2, 3, 4, 4), variant=variant), torch.zeros(2, 3, 4, 4))


@pytest.mark.parametrize("variant", ["paper", "opencv"])
def test_gradcheck(generator, variant):
    x = (torch.rand(2, 3, 3, 4, generator=generator, dtype=torch.float64) * 5 + 0.1).requires_grad_(True)
    for kw in ({}, {"light_adapt": 0.5, "color_adapt": 0.5, "intensity": 1.0}, {"contrast": 0.6}):
        assert torch.autograd.gradcheck(
            lambda t, kw=kw: tonemap_reinhard2005(t, variant=variant, gamma=2.2, **kw), (x,))


@pytest.mark.parametrize("variant", ["paper", "opencv"])
@pytest.mark.parametrize("channels", [3, 1])
def test_blocked_path_equals_the_autograd_path(generator, variant, channels, monkeypatch):
    """Without autograd the operator runs in blocks of rows, in place (small blocks here: several per image);
    it gives the autograd path's result to rounding for every adaptation mix."""
    import torchhdr.tonemap._common as common

    monkeypatch.setattr(common, "_CPU_BLOCK", 64)
    x = torch.rand(2, channels, 13, 17, generator=generator, dtype=torch.float64).pow(3) * 40
    x[1, :, 4, 5] = 0.0
    for a, c, f, m in ((1.0, 0.0, 0.0, None), (0.5, 0.5, 1.0, None), (0.0, 1.0, -2.0, 0.6), (0.3, 0.0, 0.5, None)):
        kw = {"variant": variant, "light_adapt": a, "color_adapt": c, "intensity": f, "contrast": m}
        fast = tonemap_reinhard2005(x, **kw)
        ref = tonemap_reinhard2005(x.clone().requires_grad_(True), **kw).detach()
        torch.testing.assert_close(fast, ref, rtol=0, atol=1e-12)


def test_temporal_key_smoothing_is_causal_and_steadies_the_contrast(generator):
    """temporal (batch = time): the contrast of frame i uses the log-averages of frames <= i only (so a prefix of a
    video maps as in the whole video), a window of 1 changes nothing, and a sudden change of key is spread over the
    window instead of switching at once."""
    frames = torch.rand(6, 3, 8, 10, generator=generator, dtype=torch.float64).pow(3) + 1e-3
    frames[3:] = frames[3:].pow(3)  # a change of key from frame 3 on
    for variant in ("paper", "opencv"):
        whole = tonemap_reinhard2005(frames, variant=variant, temporal=3, gamma=None)
        torch.testing.assert_close(tonemap_reinhard2005(frames[:4], variant=variant, temporal=3, gamma=None),
                                   whole[:4], rtol=0, atol=1e-12)
        torch.testing.assert_close(tonemap_reinhard2005(frames, variant=variant, temporal=1, gamma=None),
                                   tonemap_reinhard2005(frames, variant=variant, gamma=None), rtol=0, atol=0)
    ll = torch.log(torch.stack([0.2126 * f[0] + 0.7152 * f[1] + 0.0722 * f[2] for f in frames]) + 1e-6)
    own = reinhard2005_contrast(ll.unsqueeze(1))
    smooth = reinhard2005_contrast(ll.unsqueeze(1), temporal=3)
    assert torch.equal(own[0], smooth[0])
    # by definition: the key of the window-averaged log minimum, maximum and mean
    flat = ll.flatten(1)
    stats = torch.stack([flat.amin(1), flat.amax(1), flat.mean(1)])
    i = 4
    lo, hi, mean = stats[:, i - 2 : i + 1].mean(dim=1)
    torch.testing.assert_close(smooth[i], 0.3 + 0.7 * ((hi - mean) / (hi - lo)).pow(1.4))
    assert own.diff().abs().max() > 1.5 * smooth.diff().abs().max()  # the change of key is spread out
    x = (frames[:, :, :3, :3] + 0.1).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: tonemap_reinhard2005(t, temporal=0.5), (x,))
