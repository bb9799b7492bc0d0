"""Reinhard 2002 dodging-and-burning (eq. 5-9) and the temporal key smoothing (seed 003 eq. 15) for video."""

from __future__ import annotations

import math

import pytest
import torch

from torchhdr.color import luminance
from torchhdr.tonemap import (
    TonemapReinhard2002,
    reinhard2002_scale_space,
    smooth_log_average,
    tonemap_reinhard2002,
    tonemap_reinhard2002_local,
)


def gauss_blur_direct(x, sigma):
    """Sampled, normalised Gaussian (4 sigma), replicate borders, direct separable convolution (float64)."""
    r = max(1, math.ceil(4 * sigma))
    k = torch.exp(-0.5 * (torch.arange(-r, r + 1, dtype=torch.float64) / sigma) ** 2)
    k = k / k.sum()
    y = torch.nn.functional.pad(x, (r, r, r, r), mode="replicate")
    y = torch.nn.functional.conv2d(y, k.view(1, 1, 1, -1))
    return torch.nn.functional.conv2d(y, k.view(1, 1, -1, 1))


def test_scale_space_matches_direct_definition(generator):
    """V1 at the chosen scale and the choice itself equal eq. 5-8 evaluated with direct convolutions."""
    lum = torch.rand(2, 1, 20, 23, generator=generator, dtype=torch.float64).pow(3) * 4
    lum[0, :, 5:9, 5:12] *= 30  # a bright patch: edges force small scales nearby
    key, phi, eps, n, ratio = 0.18, 8.0, 0.05, 6, 1.6
    sel, idx = reinhard2002_scale_space(lum, key=key, phi=phi, epsilon=eps, scales=n, ratio=ratio)
    v = [gauss_blur_direct(lum, ratio**i / 4) for i in range(n + 1)]
    ref_sel, ref_idx = v[0].clone(), torch.zeros_like(idx)
    for i in range(n):
        s = ratio**i
        ok = (v[i] - v[i + 1]).abs() / (2**phi * key / s**2 + v[i]) < eps
        ref_sel = torch.where(ok, v[i], ref_sel)
        ref_idx = torch.where(ok, torch.full_like(ref_idx, i), ref_idx)
    assert torch.equal(idx, ref_idx)
    torch.testing.assert_close(sel, ref_sel, rtol=1e-10, atol=1e-12)
    assert int(idx.min()) < int(idx.max())  # both small and large scales occur


def test_local_operator_formula(generator):
    x = torch.rand(2, 3, 16, 18, generator=generator, dtype=torch.float64).pow(4) * 100
    out = tonemap_reinhard2002_local(x, gamma=None, scales=5)
    for i in range(2):
        lw = luminance(x[i : i + 1])
        lavg = torch.exp(torch.log(lw + 1e-6 * lw.max()).mean())
        lum = 0.18 / lavg * lw
        v1, _ = reinhard2002_scale_space(lum, scales=5)
        ref = (x[i : i + 1] * (lum / (1 + v1)) / lw).clamp(0, 1)
        torch.testing.assert_close(out[i : i + 1], ref, rtol=1e-10, atol=1e-12)


def test_constant_image_maps_like_eq3_and_the_local_operator_reduces_to_global_on_flat_regions():
    for level in (1e-3, 1.0, 1e4):
        x = torch.full((1, 1, 9, 9), level, dtype=torch.float64)
        out = tonemap_reinhard2002_local(x, gamma=None, delta=0.0)
        torch.testing.assert_close(out, torch.full_like(x, 0.18 / 1.18))
    x = torch.full((1, 1, 9, 9), 2.0, dtype=torch.float64)
    torch.testing.assert_close(tonemap_reinhard2002_local(x, delta=0.0),
                               tonemap_reinhard2002(x, white=math.inf, delta=0.0))


def test_monotone_along_a_luminance_ramp():
    """A linear ramp: surround = centre in the interior, one scale everywhere; the output rises along the ramp."""
    ramp = torch.linspace(0.01, 50.0, 240, dtype=torch.float64).view(1, 1, 1, -1).expand(1, 3, 24, -1).contiguous()
    for gamma in ("srgb", None):
        out = tonemap_reinhard2002_local(ramp, gamma=gamma)
        d = out[0, :, :, 1:] - out[0, :, :, :-1]
        assert bool((d > 0).all())


def test_monotone_in_own_luminance_for_a_fixed_scale():
    """Isolated pixels on a constant background, far apart (one scale): the output increases with each pixel's own
    luminance (eq. 9: d/dL [L / (1 + w0 L + rest)] > 0). With the full scale selection this is not guaranteed."""
    w = 12 * 40
    x = torch.full((1, 1, 9, w), 0.5, dtype=torch.float64)
    levels = torch.logspace(-2, 3, 40, dtype=torch.float64)
    x[0, 0, 4, 6::12] = levels
    out = tonemap_reinhard2002_local(x, gamma=None, scales=1)[0, 0, 4, 6::12]
    assert bool((out.diff() > 0).all())


def test_black_regions_and_half(generator):
    x = torch.rand(1, 3, 12, 12, generator=generator) * 10
    x[..., :4, :] = 0
    out = tonemap_reinhard2002_local(x)
    assert torch.equal(out[..., :4, :], torch.zeros_like(out[..., :4, :]))
    assert bool(torch.isfinite(tonemap_reinhard2002_local(x.half())).all())


# ---------------------------------------------------------------------------------------------------------------
# temporal key (video): batch = time


def test_smooth_log_average_window_and_ema():
    lavg = torch.tensor([1.0, 4.0, 16.0, 16.0], dtype=torch.float64)
    torch.testing.assert_close(smooth_log_average(lavg, temporal=2), torch.tensor([1.0, 2.0, 8.0, 16.0]).double())
    torch.testing.assert_close(smooth_log_average(lavg, temporal=3),
                               torch.tensor([1.0, 2.0, 4.0, 1024.0 ** (1 / 3)]).double())
    alpha = 0.5
    m, ref = math.log(1.0), []
    for i, v in enumerate(lavg.tolist()):
        m = math.log(v) if i == 0 else alpha * m + (1 - alpha) * math.log(v)
        ref.append(math.exp(m))
    torch.testing.assert_close(smooth_log_average(lavg, temporal=alpha), torch.tensor(ref).double())
    assert torch.equal(smooth_log_average(lavg, temporal=None), lavg)
    torch.testing.assert_close(smooth_log_average(lavg, temporal=1), lavg)
    torch.testing.assert_close(smooth_log_average(lavg, temporal=0.0), lavg)


def test_temporal_window_2_is_the_spatiotemporal_log_average_of_eq15(generator):
    """Seed 003 eq. 15 (Kang et al. 2003): the key of frame i is the log-average over frames i-1 and i."""
    video = torch.rand(4, 1, 8, 8, generator=generator, dtype=torch.float64) + 0.05
    video = video * torch.tensor([1.0, 1.0, 8.0, 8.0], dtype=torch.float64).view(4, 1, 1, 1)  # a cut at frame 2
    out = tonemap_reinhard2002(video, white=math.inf, gamma=None, delta=0.0, temporal=2)
    for i in range(4):
        frames = video[max(0, i - 1) : i + 1]
        lavg = torch.exp(torch.log(frames).mean())
        lum = 0.18 / lavg * video[i]
        torch.testing.assert_close(out[i], lum / (1 + lum))


def test_temporal_smoothing_reduces_flicker(generator):
    """A static scene whose exposure flickers by +-30 %: per-frame keys hide it (scale-invariance), a smoothed key
    follows it; the output brightness of the smoothed sequence varies less than the input."""
    base = torch.rand(1, 3, 8, 8, generator=generator, dtype=torch.float64) * 4 + 0.1
    gain = torch.tensor([1.0, 1.3, 0.7, 1.3, 0.7, 1.0], dtype=torch.float64).view(-1, 1, 1, 1)
    video = base * gain
    per_frame = tonemap_reinhard2002(video, gamma=None, white=math.inf)
    assert float(per_frame.mean(dim=(1, 2, 3)).std()) < 1e-12  # each frame renormalised on its own
    ema = tonemap_reinhard2002(video, gamma=None, white=math.inf, temporal=0.8)
    mean_ema = ema.mean(dim=(1, 2, 3))
    mean_in = video.mean(dim=(1, 2, 3))
    # the smoothed key lets the flicker through only partly: relative variation below the input's
    assert float(mean_ema.std() / mean_ema.mean()) < float(mean_in.std() / mean_in.mean())
    assert float(mean_ema.std()) > 0


def test_temporal_default_keeps_old_results_and_module(generator):
    x = torch.rand(3, 3, 6, 6, generator=generator, dtype=torch.float64) * 10
    torch.testing.assert_close(tonemap_reinhard2002(x, temporal=None), tonemap_reinhard2002(x), rtol=0, atol=0)
    op = TonemapReinhard2002(temporal=2)
    assert op.get_config()["temporal"] == 2
    torch.testing.assert_close(op(x), tonemap_reinhard2002(x, temporal=2), rtol=0, atol=0)
    local = tonemap_reinhard2002_local(x, temporal=3)
    assert torch.allclose(local[0], tonemap_reinhard2002_local(x[:1]))  # frame 0 sees only itself
    with pytest.raises(Exception, match="temporal"):
        tonemap_reinhard2002_local(x, temporal=-1)


def test_local_operators_on_a_real_hdr_image(data_dir):
    """A real OpenEXR sample (Desk, downsampled 4x): finite and in [0, 1]; dodging-and-burning keeps more local
    contrast (mean |Laplacian| of log luminance) than the global curve with the same key."""
    from torchhdr.io.exr import read_exr
    from torchhdr.tonemap import tonemap_kim_hong2006

    path = data_dir / "exr" / "ScanLines" / "Desk.exr"
    if not path.exists():
        pytest.skip(f"test data file missing: {path}")
    x = torch.nn.functional.avg_pool2d(read_exr(path).clamp_min(0)[None], 4).double()
    for out in (tonemap_reinhard2002_local(x, gamma=None), tonemap_kim_hong2006(x, gamma=None, iterations=100)):
        assert bool(torch.isfinite(out).all()) and float(out.min()) >= 0 and float(out.max()) <= 1
    glob = tonemap_reinhard2002(x, gamma=None, white=math.inf)
    loc = tonemap_reinhard2002_local(x, gamma=None)

    def detail(img):  # mean |Laplacian| of log luminance
        y = torch.log(luminance(img) + 1e-4)
        lap = y[..., 1:-1, 1:-1] * 4 - y[..., :-2, 1:-1] - y[..., 2:, 1:-1] - y[..., 1:-1, :-2] - y[..., 1:-1, 2:]
        return float(lap.abs().mean())

    assert detail(loc) > detail(glob)
