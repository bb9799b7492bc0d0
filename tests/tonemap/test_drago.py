"""tonemap_drago2003: the paper's formula, the monotone clamp, parity with cv2.createTonemapDrago on real HDR images."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchhdr.color import luminance
from torchhdr.tonemap import _common, drago2003_peak, tonemap_drago2003

EXR = ["ScanLines/Desk.exr", "ScanLines/MtTamWest.exr", "ScanLines/StillLife.exr", "ScanLines/CandleGlass.exr"]


def reference(radiance, bias=0.85, ld_max=100.0, saturation=1.0, delta=1e-6):
    """Eq. 4 of Drago et al. 2003 per image in float64, straight from the definition (pixels with L_w > 0)."""
    out = []
    for img in radiance.double():
        lw = luminance(img[None])[0]
        lwa = torch.exp(torch.log(lw + delta * lw.max()).mean())
        x, xmax = lw / lwa, lw.max() / lwa
        p = math.log(bias) / math.log(0.5)
        ld = ld_max * 0.01 / torch.log10(xmax + 1) * torch.log(x + 1) / torch.log(2 + 8 * (x / xmax) ** p)
        out.append(((img / lw) ** saturation * ld).clamp(0, 1))
    return torch.stack(out)


def test_matches_paper_formula(dtype, device, generator):
    x = (torch.rand(3, 3, 9, 11, generator=generator, dtype=torch.float64) + 1e-3).pow(4)
    x = x * torch.tensor([1.0, 500.0, 1e-2]).view(3, 1, 1, 1).double()
    tol = 1e-12 if dtype == torch.float64 else 3e-6
    for kw in ({}, {"bias": 0.7, "ld_max": 80.0}, {"saturation": 0.6}, {"bias": 1.0}):
        out = tonemap_drago2003(x.to(dtype=dtype, device=device), gamma=None, **kw)
        assert out.dtype == dtype
        torch.testing.assert_close(out.double().cpu(), reference(x, **kw), rtol=tol, atol=tol)


def test_brightest_grey_maps_to_ld_max_and_srgb_encoding(generator):
    x = torch.rand(2, 1, 6, 6, generator=generator, dtype=torch.float64) * 50
    out = tonemap_drago2003(x, gamma=None, ld_max=80.0)
    torch.testing.assert_close(out.amax(dim=(1, 2, 3)), torch.full((2,), 0.8, dtype=torch.float64))
    from torchhdr.color import linear_to_srgb

    torch.testing.assert_close(tonemap_drago2003(x), linear_to_srgb(tonemap_drago2003(x, gamma=None)))


def test_peak_clamp_only_where_the_curve_turns_down():
    p = math.log(0.85) / math.log(0.5)
    xmax = torch.tensor([10.0, 1e3, 1e5, 1e8, 1e12], dtype=torch.float64)
    tpk = drago2003_peak(xmax, bias=0.85)
    t = torch.logspace(-12, 0, 20001, dtype=torch.float64)
    for m, tp in zip(xmax.tolist(), tpk.tolist()):
        f = torch.log1p(m * t) / torch.log(2 + 8 * t**p)
        best = float(t[f.argmax()])
        assert tp == pytest.approx(best, rel=2e-3)  # the maximiser of the curve on (0, 1]
    assert tpk[:2].tolist() == [1.0, 1.0] and float(tpk[-1]) < 1.0  # (rising to the end for moderate ranges)


def test_blocks_and_temporal(generator, monkeypatch):
    x = torch.rand(4, 3, 8, 10, generator=generator, dtype=torch.float64) * 20
    x[2] *= 100
    for variant, kw in (("paper", {}), ("opencv", {"gamma": 1.0})):
        out = tonemap_drago2003(x, variant=variant, **kw)
        with monkeypatch.context() as m:
            m.setattr(_common, "_CPU_BLOCK", 3 * 4 * 10 * 2)
            torch.testing.assert_close(tonemap_drago2003(x, variant=variant, **kw), out, rtol=0, atol=1e-15)
        # temporal=1 / 0.0 are no smoothing; a window shares the key: frames 1 and 2 differ from the per-frame result
        torch.testing.assert_close(tonemap_drago2003(x, variant=variant, temporal=1, **kw), out)
        torch.testing.assert_close(tonemap_drago2003(x, variant=variant, temporal=0.0, **kw), out)
        sm = tonemap_drago2003(x, variant=variant, temporal=2, **kw)
        torch.testing.assert_close(sm[0], out[0])
        assert not torch.allclose(sm[2], out[2])


def test_gradcheck(generator):
    x = (torch.rand(1, 3, 3, 3, generator=generator, dtype=torch.float64) * 5 + 0.1).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: tonemap_drago2003(t, gamma=None), (x,))


def _exr(data_dir, name):
    from torchhdr.io.exr import read_exr

    path = data_dir / "exr" / name
    if not path.exists():
        pytest.skip(f"test data file missing: {path}")
    return read_exr(path).clamp_min(0.0)  # the samples hold a few slightly negative values


@pytest.mark.parametrize("name", EXR)
def test_opencv_parity_on_real_hdr_images(data_dir, name):
    """cv2.createTonemapDrago (float32 BGR) vs the ``opencv`` variant (float32 RGB): within 2e-6 (linear output,
    OpenCV's defaults) and 1e-4 (gamma 2.2 / saturation 0.8) on every pixel where OpenCV is finite (it gives NaN at
    black pixels, we give 0)."""
    cv2 = pytest.importorskip("cv2")
    x = _exr(data_dir, name)
    assert bool(torch.isfinite(x).all())
    bgr = np.ascontiguousarray(x.permute(1, 2, 0).numpy()[..., ::-1])
    for (gamma, sat, bias), tol in (((1.0, 1.0, 0.85), 2e-6), ((2.2, 0.8, 0.85), 1e-4), ((1.0, 1.0, 0.9), 2e-6)):
        ref = cv2.createTonemapDrago(gamma, sat, bias).process(bgr)[..., ::-1]
        ours = tonemap_drago2003(x[None], variant="opencv", gamma=gamma, saturation=sat, bias=bias)
        ours = ours[0].permute(1, 2, 0).numpy()
        fin = np.isfinite(ref)
        assert fin.mean() > 0.98
        err = np.abs(ref[fin] - ours[fin])
        assert err.max() <= tol, (name, gamma, sat, bias, err.max())
        assert np.all(ours[~fin] == 0)  # OpenCV's NaN pixels are black ones


def test_opencv_preset_builds_the_parity_variant(data_dir):
    import yaml

    from torchhdr.pipeline import build_op
    from torchhdr.pipeline.config import CONFIG_DIR

    preset = yaml.safe_load((CONFIG_DIR / "ops" / "tonemap" / "drago_opencv.yaml").read_text())
    op = build_op(preset["op"], preset["args"])
    x = _exr(data_dir, EXR[0])[None]
    torch.testing.assert_close(op(x), tonemap_drago2003(x, variant="opencv", gamma=1.0), rtol=0, atol=0)


@pytest.mark.parametrize("channels", [3, 1])
def test_opencv_variant_gradcheck(generator, channels):
    """The ``opencv`` variant is differentiable (whole images, out of place, when the input requires grad); at
    gamma 1 / saturation 1 (the ``drago_opencv`` preset) also at the image minimum, which maps to exactly 0."""
    x = (torch.rand(2, channels, 3, 3, generator=generator, dtype=torch.float64) * 5 + 0.1).requires_grad_(True)
    for kw in ({}, {"temporal": 2}, {"bias": 0.5}):
        assert torch.autograd.gradcheck(lambda t, kw=kw: tonemap_drago2003(t, variant="opencv", gamma=1.0, **kw), (x,))


@pytest.mark.parametrize("channels", [3, 1])
def test_opencv_variant_autograd_path_matches_the_blocked_path(generator, monkeypatch, channels):
    x = torch.rand(3, channels, 37, 45, generator=generator) ** 5 * 1e3
    x[1] *= 1e-3
    for kw in ({"gamma": 1.0}, {"gamma": 2.2, "saturation": 0.8}, {"gamma": None, "bias": 0.05}, {"temporal": 2}):
        with monkeypatch.context() as m:
            m.setattr(_common, "_CPU_BLOCK", channels * 45 * 5)  # several blocks
            fast = tonemap_drago2003(x, variant="opencv", **kw)
        slow = tonemap_drago2003(x.clone().requires_grad_(True), variant="opencv", **kw)
        assert slow.requires_grad
        torch.testing.assert_close(slow.detach(), fast, rtol=0, atol=3e-6)


def test_gradient_finite_at_black_pixels(generator):
    x = torch.rand(2, 3, 4, 4, generator=generator, dtype=torch.float64) * 5 + 0.1
    x[0, :, 1, 2] = 0.0  # a black pixel (u = 0: the power's slope is infinite there, the map's is not)
    x[1, :, 0, 0] = x[1].amin()  # the opencv variant's minimum in every channel: grey 0 there
    for variant in ("paper", "opencv"):
        t = x.clone().requires_grad_(True)
        tonemap_drago2003(t, variant=variant, gamma=1.0).sum().backward()
        assert bool(torch.isfinite(t.grad).all()), variant


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_opencv_variant_output_spans_exactly_zero_to_one(generator, dtype):
    """The final stretch needs no clamp: the output's minimum is exactly 0 and its maximum is within a few ulp of 1
    and never above it, for every image of a batch of very different ranges."""
    scale = torch.logspace(-12, 30, 6, dtype=dtype).view(6, 1, 1, 1)  # ranges > DBL_EPSILON: OpenCV stretches
    x = (torch.rand(6, 3, 23, 31, generator=generator, dtype=dtype) ** 6 + 0.01) * scale  # min > 0 everywhere
    for kw in ({}, {"bias": 0.3}, {"saturation": 1.4}):
        out = tonemap_drago2003(x, variant="opencv", gamma=1.0, **kw)
        assert bool((out.amin(dim=(1, 2, 3)) == 0).all())
        top = out.amax(dim=(1, 2, 3))
        assert bool((top <= 1).all()) and bool((top >= 1 - 8 * torch.finfo(dtype).eps).all()), top
