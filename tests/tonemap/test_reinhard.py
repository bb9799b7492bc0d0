"""tonemap_reinhard2002: the paper's formulas, per-image statistics, black pixels, scale invariance."""

from __future__ import annotations

import math

import pytest
import torch

from torchhdr.color import linear_to_srgb, luminance
from torchhdr.core.errors import ConfigError, DTypeError, ShapeError, ValueRangeError
from torchhdr.tonemap import TonemapReinhard2002, _common, reinhard2002_statistics, tonemap_reinhard2002


def reference(radiance, key=0.18, white=None, delta=1e-6):
    """Eq. 1-4 of Reinhard et al. 2002 per image in float64, straight from the definitions (Lw > 0 pixels)."""
    x = radiance.double()
    out = []
    for img in x:
        lw = luminance(img[None])[0]
        lmax = lw.max()
        lavg = torch.exp(torch.log(lw + delta * lmax).mean())
        lum = key / lavg * lw
        lwhite = lum.max() if white is None else torch.tensor(white, dtype=torch.float64)
        ld = lum * (1 + lum / lwhite**2) / (1 + lum)
        out.append((img * ld / lw).clamp(0, 1))
    return torch.stack(out)


def hdr_batch(generator, dtype=torch.float64, device="cpu"):
    base = torch.rand(3, 3, 12, 10, generator=generator, dtype=torch.float64) + 1e-3
    scale = torch.tensor([1.0, 300.0, 1e-3], dtype=torch.float64).view(3, 1, 1, 1)
    return (base.pow(4) * scale).to(dtype=dtype, device=device)


def test_matches_paper_formulas(dtype, device, generator):
    x = hdr_batch(generator, dtype, device)
    for white in (None, 2.0, math.inf):
        out = tonemap_reinhard2002(x, white=white, gamma=None)
        ref = reference(x.cpu(), white=None if white is None else white)
        assert out.dtype == dtype and out.shape == x.shape
        tol = 1e-12 if dtype == torch.float64 else 2e-6
        torch.testing.assert_close(out.double().cpu(), ref, rtol=tol, atol=tol)


def test_output_range_and_display_encodings(generator):
    x = hdr_batch(generator)
    lin = tonemap_reinhard2002(x, gamma=None)
    assert float(lin.min()) >= 0 and float(lin.max()) <= 1
    torch.testing.assert_close(tonemap_reinhard2002(x), linear_to_srgb(lin))
    torch.testing.assert_close(tonemap_reinhard2002(x, gamma=2.2), lin.clamp_min(1e-300).pow(1 / 2.2))
    # with white=None the brightest pixel's luminance maps exactly to 1 (eq. 4 at L = L_white)
    grey = x[:, :1]
    lin_grey = tonemap_reinhard2002(grey, gamma=None)
    torch.testing.assert_close(lin_grey.amax(dim=(1, 2, 3)), torch.ones(3, dtype=torch.float64))


def test_black_pixels_and_all_zero_images(dtype):
    x = torch.rand(2, 3, 6, 6, dtype=dtype) * 10
    x[0, :, 0, 0] = 0.0
    x[1] = 0.0
    for gamma in ("srgb", 2.2, None):
        out = tonemap_reinhard2002(x, gamma=gamma)
        assert bool(torch.isfinite(out).all())
        assert torch.equal(out[0, :, 0, 0], torch.zeros(3, dtype=dtype))
        assert torch.equal(out[1], torch.zeros_like(out[1]))
    tiny = torch.full((1, 3, 4, 4), 1e-30, dtype=torch.float32)
    tiny[..., 0, 0] = 0
    out = tonemap_reinhard2002(tiny, gamma=None)
    assert bool(torch.isfinite(out).all()) and float(out.max()) > 0.5  # the level of the radiance does not matter


def test_scale_invariant_with_white_none(dtype, generator):
    x = hdr_batch(generator, dtype)
    out = tonemap_reinhard2002(x)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    for factor in (2.0, 1000.0, 1e-4):
        torch.testing.assert_close(tonemap_reinhard2002(x * factor), out, rtol=tol, atol=tol)
    # white is given in units of the scaled luminance L, so a fixed white point is scale-invariant too
    torch.testing.assert_close(tonemap_reinhard2002(x * 8, white=3.0), tonemap_reinhard2002(x, white=3.0), rtol=tol,
                               atol=tol)


def test_monotone_in_luminance():
    ramp = torch.logspace(-4, 3, 2000, dtype=torch.float64).view(1, 1, 1, -1).expand(1, 3, 1, -1).contiguous()
    for white in (None, math.inf, 50.0):
        out = tonemap_reinhard2002(ramp, white=white)[0, 0, 0]
        lin = tonemap_reinhard2002(ramp, white=white, gamma=None)[0, 0, 0]
        diff = out[1:] - out[:-1]
        assert bool((diff >= 0).all())
        assert bool((diff[lin[1:] < 1] > 0).all())  # strictly increasing until white


def test_constant_image_maps_to_key_curve():
    """A constant image has L = key everywhere (eq. 2), so with white=inf it maps to key / (1 + key) (eq. 3)."""
    x = torch.full((1, 1, 4, 4), 7.0, dtype=torch.float64)
    out = tonemap_reinhard2002(x, key=0.36, white=math.inf, gamma=None, delta=0.0)
    torch.testing.assert_close(out, torch.full_like(x, 0.36 / 1.36))


def test_statistics_per_image_vectorised(generator):
    x = hdr_batch(generator)
    lum = luminance(x)
    lmax, lavg, scale = reinhard2002_statistics(lum, key=0.18, delta=1e-6)
    for i in range(3):
        assert float(lmax[i]) == pytest.approx(float(lum[i].max()))
        expected = math.exp(float(torch.log(lum[i] + 1e-6 * lum[i].max()).mean()))
        assert float(lavg[i]) == pytest.approx(expected, rel=1e-12)
        assert float(scale[i]) == pytest.approx(0.18 / expected, rel=1e-12)


def test_batched_equals_per_item_and_blocks(generator, monkeypatch):
    x = hdr_batch(generator)
    out = tonemap_reinhard2002(x)
    for i in range(3):
        torch.testing.assert_close(out[i : i + 1], tonemap_reinhard2002(x[i : i + 1]), rtol=0, atol=1e-15)
    monkeypatch.setattr(_common, "_CPU_BLOCK", 3 * 3 * 10 * 2)
    torch.testing.assert_close(tonemap_reinhard2002(x), out, rtol=0, atol=1e-15)


def test_gradcheck_and_half(generator):
    x = (torch.rand(1, 3, 3, 3, generator=generator, dtype=torch.float64) * 5 + 0.1).requires_grad_(True)
    for gamma in (None, "srgb"):
        assert torch.autograd.gradcheck(lambda t, g=gamma: tonemap_reinhard2002(t, gamma=g, white=math.inf), (x,))
    assert torch.autograd.gradcheck(lambda t: tonemap_reinhard2002(t, gamma=None), (x,))
    h = tonemap_reinhard2002(x.detach().half())
    assert h.dtype == torch.float16 and bool(torch.isfinite(h).all())
    torch.testing.assert_close(h.float(), tonemap_reinhard2002(x.detach().half().float()), rtol=0, atol=2e-3)


def test_module_equals_function_and_input_untouched(generator, device):
    x = hdr_batch(generator, device=device)
    before = x.clone()
    op = TonemapReinhard2002(key=0.36, gamma=2.2)
    assert op.op_name == "tonemap.reinhard2002"
    assert op.get_config() == {"key": 0.36, "white": None, "gamma": 2.2, "delta": 1e-6, "temporal": None}
    torch.testing.assert_close(op(x), tonemap_reinhard2002(x, key=0.36, gamma=2.2), rtol=0, atol=0)
    assert torch.equal(x, before)


def test_memorial_radiance_end_to_end(data_dir):
    """Merged real radiance: display image in [0, 1], finite, mid-grey log-average as the key asks."""
    import numpy as np

    cv2 = pytest.importorskip("cv2")
    import yaml

    from torchhdr.merge import merge_debevec

    folder = data_dir / "stacks" / "memorial"
    if not (folder / "stack.yaml").exists():
        pytest.skip("memorial stack missing")
    meta = yaml.safe_load((folder / "stack.yaml").read_text())
    names = meta["images"][::3]
    frames = np.stack([cv2.imread(str(folder / n))[..., ::-1] for n in names])
    images = torch.from_numpy(frames).permute(0, 3, 1, 2).contiguous().float().div(255)[None]
    t = torch.tensor(meta["exposure_times"][::3])[None]
    lut = torch.linspace(0, 1, 256).pow(2.2).clamp_min(1e-4).expand(3, 256)
    rad, _ = merge_debevec(images, t, lut)
    out = tonemap_reinhard2002(rad, white=math.inf, gamma=None)
    assert bool(torch.isfinite(out).all()) and float(out.min()) >= 0 and float(out.max()) <= 1
    # grey check of eq. 2 on the real data: with white=inf, L_d = L / (1 + L) => L = L_d / (1 - L_d)
    grey = luminance(rad)
    ld = tonemap_reinhard2002(grey, key=0.18, white=math.inf, gamma=None, delta=1e-6).double()
    lum_scaled = ld / (1 - ld)
    lmax = lum_scaled.max()
    log_avg = torch.exp(torch.log(lum_scaled + 1e-6 * lmax).mean())
    assert float(log_avg) == pytest.approx(0.18, rel=1e-3)


@pytest.mark.parametrize(
    "x, kw, err, msg",
    [
        (torch.rand(3, 4, 4), {}, ShapeError, r"radiance: expected a 4-D tensor \(B, C, H, W\)"),
        (torch.rand(1, 2, 4, 4), {}, ShapeError, "radiance: expected 1 or 3 channels, got 2"),
        (torch.ones(1, 3, 2, 2, dtype=torch.int32), {}, DTypeError, "radiance: expected a floating-point"),
        (torch.full((1, 3, 2, 2), float("nan")), {}, ValueRangeError, "radiance: expected finite values, got 12 NaN"),
        (torch.full((1, 3, 2, 2), float("inf")), {}, ValueRangeError,
         "radiance: expected finite values, got 0 NaN and 12 Inf"),
        (-torch.rand(1, 3, 2, 2) - 0.1, {}, ValueRangeError, r"radiance: expected values >= 0.0"),
        (torch.rand(1, 3, 2, 2), {"key": 0}, ConfigError, "key: expected a finite number > 0"),
        (torch.rand(1, 3, 2, 2), {"white": -1.0}, ConfigError, "white: expected None, a number > 0 or inf"),
        (torch.rand(1, 3, 2, 2), {"gamma": "rec709"}, ConfigError,
         "gamma: expected 'srgb', a finite number > 0 or None"),
        (torch.rand(1, 3, 2, 2), {"delta": -1e-3}, ConfigError, "delta: expected a finite number >= 0"),
    ],
)
def test_bad_input(x, kw, err, msg):
    with pytest.raises(err, match=msg):
        tonemap_reinhard2002(x, **kw)
    if kw:
        with pytest.raises(err, match=msg):
            TonemapReinhard2002(**kw)
