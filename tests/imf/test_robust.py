"""imf.robust: robust intensity mapping functions under large motion (Badki et al. 2015, seed 001 section 3.2)."""

from __future__ import annotations

import pytest
import torch

from torchhdr.core.errors import ConfigError, DTypeError, ShapeError, ValueRangeError
from torchhdr.imf import (
    IMFRobust,
    histogram_modes,
    imf_histogram,
    imf_robust,
    joint_histograms,
    level_histograms,
    monotone_hermite,
    ransac_monotone_spline,
)
from torchhdr.testing import response_dorf, synthetic_stack

LO, HI = 0.05, 0.95  # "unsaturated": both the level and its true image lie in [LO, HI]
H, W = 64, 96


def true_imf(s, levels: int) -> torch.Tensor:
    """Ground-truth tau_n(z) = f(min(k_n g(z), 1)), k_n = t_ref / t_n, per channel: (B, N, C, L) float64."""
    b, n = s.exposure.shape
    c = s.images.shape[2]
    z = torch.linspace(0, 1, levels, dtype=torch.float64).reshape(1, 1, 1, levels).expand(1, c, 1, levels)
    x = s.forward_response.inverse(z)  # sensor exposure X with f(X) = z, (1, C, 1, L)
    t = s.exposure.double().cpu()
    k = t[:, s.reference : s.reference + 1] / t
    xr = (x[None] * k[:, :, None, None, None]).clamp(0, 1)
    return s.forward_response.forward(xr.reshape(b * n, c, 1, levels)).reshape(b, n, c, levels)


def unsaturated(tt: torch.Tensor) -> torch.Tensor:
    z = torch.linspace(0, 1, tt.shape[-1], dtype=torch.float64)
    return (z >= LO) & (z <= HI) & (tt >= LO) & (tt <= HI)


def errors(tau: torch.Tensor, tt: torch.Tensor, sel: torch.Tensor, n: int) -> tuple[float, float]:
    """(max, mean) |tau - truth| of frame n over the selected levels, in 8-bit steps."""
    e = (tau.double().cpu() - tt).abs()[:, n][sel[:, n]] * 255
    return float(e.max()), float(e.mean())


def dorf(data_dir, index: int):
    from ..conftest import need

    return response_dorf(str(need(data_dir / "crf" / "dorf" / "dorf_201_curves.npz")), index)


@pytest.fixture(scope="module")
def stack8():
    return synthetic_stack(frames=3, height=H, width=W, bits=8, generator=3)


def paste(images: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Frame n with a 32x48 patch (25 % of the pixels) copied from elsewhere in it, and the mask of that patch."""
    out = images.clone()
    out[:, n, :, 8:40, 8:56] = images[:, n, :, 32:64, 48:96]
    mask = torch.ones(images.shape[0], images.shape[1], 1, H, W, dtype=torch.bool)
    mask[:, n, :, 8:40, 8:56] = False
    return out, mask


# ------------------------------------------------------------------------------------------------ monotone_hermite
def test_monotone_hermite_interpolates_is_monotone_and_matches_scipy(dtype):
    g = torch.Generator().manual_seed(0)
    xk = torch.rand(4, 3, 6, generator=g, dtype=torch.float64).add(0.05).cumsum(-1)
    yk = torch.rand(4, 3, 6, generator=g, dtype=torch.float64).cumsum(-1)
    yk[0, 0, 2:4] = yk[0, 0, 2]  # a flat stretch stays flat
    xk, yk = xk.to(dtype), yk.to(dtype)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    assert torch.allclose(monotone_hermite(xk, yk, xk), yk, atol=tol, rtol=0)
    q = torch.linspace(0, 1, 2001, dtype=dtype) * (xk[..., -1:] + 0.2) - 0.1
    y = monotone_hermite(xk, yk, q)
    assert y.shape == (4, 3, 2001) and y.dtype == dtype
    assert bool((y.diff(dim=-1) >= -tol).all())
    assert torch.allclose(y[..., 0], yk[..., 0]) and torch.allclose(y[..., -1], yk[..., -1])  # constant outside
    flat = monotone_hermite(xk[0, 0], yk[0, 0], torch.linspace(float(xk[0, 0, 2]), float(xk[0, 0, 3]), 50,
                                                                 dtype=dtype))
    assert torch.allclose(flat, yk[0, 0, 2].expand(50), atol=tol)
    from scipy.interpolate import PchipInterpolator

    for i in range(4):
        for c in range(3):
            inside = torch.linspace(float(xk[i, c, 0]), float(xk[i, c, -1]), 300, dtype=torch.float64)
            ref = PchipInterpolator(xk[i, c].double().numpy(), yk[i, c].double().numpy())(inside.numpy())
            got = monotone_hermite(xk[i, c], yk[i, c], inside.to(dtype)).double()
            assert torch.allclose(got, torch.from_numpy(ref), atol=100 * tol), (i, c)
    # K = 2: the straight line; leading dims broadcast
    line = monotone_hermite(torch.tensor([0.0, 1.0]), torch.tensor([0.2, 0.6]), torch.rand(5, 7, generator=g))
    assert line.shape == (5, 7)


def test_monotone_hermite_bad_input():
    with pytest.raises(ShapeError, match=r"x_knots, y_knots: expected one shape"):
        monotone_hermite(torch.rand(4), torch.rand(5), torch.rand(3))
    with pytest.raises(ShapeError, match=r"K >= 2"):
        monotone_hermite(torch.rand(1), torch.rand(1), torch.rand(3))
    with pytest.raises(ValueRangeError, match=r"strictly increasing"):
        monotone_hermite(torch.tensor([0.0, 0.5, 0.5]), torch.rand(3), torch.rand(3))
    with pytest.raises(DTypeError, match=r"floating-point"):
        monotone_hermite(torch.arange(3), torch.rand(3), torch.rand(3))
    with pytest.raises(ShapeError, match=r"leading dims broadcastable"):
        monotone_hermite(torch.rand(2, 3).cumsum(-1), torch.rand(2, 3), torch.rand(4, 5))


# ------------------------------------------------------------------------------------------- sub-steps
def test_joint_histograms_counts_pairs():
    g = torch.Generator().manual_seed(1)
    x = torch.randint(0, 256, (2, 3, 2, 5, 7), generator=g).float() / 255
    m = torch.rand(2, 3, 1, 5, 7, generator=g) > 0.3
    j = joint_histograms(x, m, reference=1)
    assert j.shape == (2, 3, 2, 256, 256) and j.dtype == torch.int64
    k = torch.round(x * 255).long()
    for b in range(2):
        for n in range(3):
            for c in range(2):
                both = (m[b, n, 0] & m[b, 1, 0]).flatten()
                cell = (k[b, n, c].flatten() * 256 + k[b, 1, c].flatten())[both]
                expect = torch.bincount(cell, minlength=256 * 256).reshape(256, 256)
                assert torch.equal(j[b, n, c], expect)
    assert int(j[0, 1, 0].diagonal().sum()) == int(j[0, 1, 0].sum())  # the reference against itself


def test_histogram_modes_finds_the_dominant_cluster():
    j = torch.zeros(2, 256, 256)
    j[0, 100, 170:191] = 10.0  # bin of x = 100/255: dominant cluster centred at 180 ...
    j[0, 100, 20:23] = 40.0  # ... a narrower but smaller cluster (120 px vs 210 px)
    j[0, 101, 180] = 30.0  # same bin (x levels 100..103)
    j[1, 0, 50] = 99.0  # clipped x (level 0): left out
    x, y, s = histogram_modes(j, bins=64)
    assert x.shape == y.shape == s.shape == (2, 64)
    assert abs(float(y[0, 25]) * 255 - 180) < 0.6
    assert int(s[0, 25]) == 240 and abs(float(x[0, 25]) * 255 - (100 * 210 + 101 * 30) / 240) < 1e-6
    assert float(s[1].sum()) == 0.0 and float(s[0].sum()) == 240  # clipped level and empty bins carry nothing
    for kernel in ("flat", "gaussian"):
        _, yk, _ = histogram_modes(j, bins=64, kernel=kernel, bandwidth=0.05)
        assert abs(float(yk[0, 25]) * 255 - 180) < 1.0, kernel
    with pytest.raises(ConfigError, match=r"kernel: expected one of 'flat', 'gaussian'"):
        histogram_modes(j, kernel="box")
    with pytest.raises(ShapeError, match=r"joint: expected counts"):
        histogram_modes(torch.zeros(10, 10), bins=64)


def test_ransac_rejects_outlier_modes_and_is_deterministic():
    xs = torch.linspace(0.05, 0.95, 40, dtype=torch.float64)
    ys = xs.pow(0.6)
    ys[10:18] = 0.15  # a coherent block of outliers (20 % of the points)
    lut, inl, found = ransac_monotone_spline(xs, ys, iterations=300, generator=0)
    assert bool(found) and lut.shape == (1024,)
    assert not bool(inl[10:18].any()) and bool(inl[:10].all()) and int(inl.sum()) >= 30
    grid = torch.linspace(0, 1, 1024, dtype=torch.float64)
    ok = (grid > 0.05) & (grid < 0.95)
    assert float((lut - grid.pow(0.6)).abs()[ok].max()) < 0.05  # the spline follows the inlier curve
    assert bool((lut.diff() >= 0).all()) and float(lut[0]) == 0 and float(lut[-1]) == 1
    again = ransac_monotone_spline(xs, ys, iterations=300, generator=0)
    assert torch.equal(lut, again[0]) and torch.equal(inl, again[1])
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    assert torch.equal(ransac_monotone_spline(xs, ys, generator=g1)[0], ransac_monotone_spline(xs, ys, generator=g2)[0])
    # weights: a heavy outlier block outweighs the curve
    w = torch.ones_like(xs)
    w[10:18] = 100.0
    _, inl_w, _ = ransac_monotone_spline(xs, ys, weights=w, iterations=300)
    assert bool(inl_w[10:18].all())
    # too few valid points for any hypothesis: not found, identity LUT, no inliers
    valid = torch.zeros(40, dtype=torch.bool)
    lut0, inl0, found0 = ransac_monotone_spline(xs, ys, valid)
    assert not bool(found0) and not bool(inl0.any()) and torch.allclose(lut0, grid)


# ------------------------------------------------------------------------------------------------- imf_robust
def test_static_stack_matches_truth_and_histogram(stack8, device, dtype):
    s = stack8
    images = s.images.to(device, dtype)
    tau = imf_robust(images)
    assert tau.shape == (1, 3, 3, 256) and tau.dtype == dtype and tau.device.type == device.type
    tt = true_imf(s, 256)
    sel = unsaturated(tt) & (level_histograms(s.images) > 0)
    hist = imf_histogram(images).double().cpu()
    for n in (0, 2):
        assert int(sel[0, n].sum()) > 150
        mx, _ = errors(tau, tt, sel, n)
        # measured 0.75/255 (frame 0) and 0.18/255 (frame 2): no static pixel is lost
        assert mx <= 2.0, (n, mx)
        assert float((tau[0, n].double().cpu() - hist[0, n]).abs()[sel[0, n]].max()) <= 1 / 255


@pytest.mark.parametrize("curve", [None, 50, 150], ids=["gamma", "dorf50", "dorf150"])
def test_static_stack_dorf_curves(curve, data_dir):
    resp = "gamma" if curve is None else dorf(data_dir, curve)
    s = synthetic_stack(frames=3, height=H, width=W, response=resp, generator=5)
    tau = imf_robust(s.images)
    tt = true_imf(s, 256)
    sel = unsaturated(tt) & (level_histograms(s.images) > 0)
    for n in (0, 2):
        mx, mean = errors(tau, tt, sel, n)
        assert mx <= 2.0 and mean <= 0.5, (curve, n, mx, mean)


@pytest.mark.parametrize("curve", [None, 50, 10], ids=["gamma", "dorf50", "dorf10"])
@pytest.mark.parametrize("n", [0, 2])
def test_pasted_object_biases_histogram_but_not_robust(curve, n, data_dir):
    """THE property: a patch of 25 % of the pixels copied into frame n from elsewhere."""
    resp = "gamma" if curve is None else dorf(data_dir, curve)
    s = synthetic_stack(frames=3, height=H, width=W, response=resp, generator=3)
    images, static = paste(s.images, n)
    tt = true_imf(s, 256)
    sel = unsaturated(tt) & (level_histograms(s.images, static) > 0)  # levels that static pixels take
    assert int(sel[0, n].sum()) > 100
    h_max, h_mean = errors(imf_histogram(images), tt, sel, n)
    r_max, r_mean = errors(imf_robust(images), tt, sel, n)
    # measured: histogram 37-58/255 max, 18-28/255 mean; robust 0.3-3.7/255 max, 0.06-0.15/255 mean
    assert h_max >= 20 and h_mean >= 8, (h_max, h_mean)
    assert r_max <= 5 and r_mean <= 0.5, (r_max, r_mean)
    # the other frame is untouched: both agree with the truth there
    other = 2 - n
    assert errors(imf_robust(images), tt, sel, other)[0] <= 2


@pytest.mark.parametrize("seed", [1, 3])
def test_synthetic_moving_objects(seed):
    s = synthetic_stack(frames=3, height=H, width=W, moving_objects=3, generator=seed)
    tt = true_imf(s, 256)
    sel = unsaturated(tt) & (level_histograms(s.images, s.masks & s.masks[:, 1:2]) > 0)
    h_max = max(errors(imf_histogram(s.images), tt, sel, n)[0] for n in (0, 2))
    r = [errors(imf_robust(s.images), tt, sel, n) for n in (0, 2)]
    # measured: histogram 32 and 75/255 max; robust <= 1.3/255 max, <= 0.2/255 mean
    assert h_max >= 20
    assert max(m for m, _ in r) <= 3 and max(a for _, a in r) <= 0.5, r


def test_mask_is_respected(stack8):
    s = stack8
    images, static = paste(s.images, 0)
    tt = true_imf(s, 256)
    sel = unsaturated(tt) & (level_histograms(s.images, static) > 0)
    mx, _ = errors(imf_robust(images, static), tt, sel, 0)
    assert mx <= 2
    assert torch.equal(imf_robust(images, static[:, :, :, :, :]), imf_robust(images, static.expand(1, 3, 3, H, W)))


def _rot180(b: int, n: int, h: int, w: int) -> torch.Tensor:
    m = torch.tensor([[-1.0, 0.0, w - 1.0], [0.0, -1.0, h - 1.0], [0.0, 0.0, 1.0]])
    return m.expand(b, n, 3, 3).clone()


def test_homography_recovers_unwarped_result(stack8, device, dtype):
    s = stack8
    images = s.images.to(device, dtype)
    rotated = images.clone()
    rotated[:, 2] = images[:, 2].flip(-1, -2)  # frame 2 seen upside down: H maps reference p to its position
    hom = torch.eye(3, dtype=dtype, device=device).expand(1, 3, 3, 3).clone()
    hom[:, 2] = _rot180(1, 1, H, W)[:, 0].to(device, dtype)
    hom[:, 1] = _rot180(1, 1, H, W)[:, 0].to(device, dtype)  # the reference's entry is ignored
    expect = imf_robust(images)
    got = imf_robust(rotated, homography=hom)
    assert torch.allclose(got, expect, atol=1e-5)
    tt = true_imf(s, 256)
    sel = unsaturated(tt) & (level_histograms(s.images) > 0)
    # without the homography the pairs are scrambled: the estimate degrades
    assert errors(imf_robust(rotated), tt, sel, 2)[0] > 4 * max(errors(got, tt, sel, 2)[0], 0.5)


def test_homography_translation_excludes_pixels_outside():
    dx, dy = 7, -5
    shifts = torch.tensor([[0, 0], [0, 0], [dx, dy]])
    s = synthetic_stack(frames=3, height=H, width=W, shifts=shifts, generator=3)
    base = synthetic_stack(frames=3, height=H, width=W, generator=3)
    images = s.images.clone()
    # frame 2(x, y) = reference view(x + dx, y + dy): the reference pixel p is at p - (dx, dy) in frame 2
    hom = torch.eye(3).expand(1, 3, 3, 3).clone()
    hom[0, 2, 0, 2], hom[0, 2, 1, 2] = -dx, -dy
    # garbage where frame 2 sees beyond the reference view would be used only if out-of-frame pixels counted
    tau = imf_robust(images, homography=hom)
    tt = true_imf(base, 256)
    sel = unsaturated(tt) & (level_histograms(base.images) > 0)
    assert errors(tau, tt, sel, 2)[0] <= 2.5
    assert torch.equal(tau[:, 0], imf_robust(images)[:, 0])  # other frames untouched by frame 2's homography
    # a mask that rules out a strip of frame 2 moves with the warp: the result only uses valid pixels
    mask = torch.ones(1, 3, 1, H, W, dtype=torch.bool)
    mask[:, 2, :, :, :20] = False
    images[:, 2, :, :, :20] = 1.0 - images[:, 2, :, :, :20]  # corrupt what the mask rules out
    tau_m = imf_robust(images, mask, hom)
    assert errors(tau_m, tt, sel, 2)[0] <= 2.5


def test_reference_identity_monotone_and_range(stack8, device, dtype):
    images = stack8.images.to(device, dtype)
    grid = torch.linspace(0, 1, 256, dtype=dtype, device=device).expand(3, 256)
    for ref in (0, 1, 2, -1):
        tau = imf_robust(images, reference=ref, ransac_iterations=100)
        assert bool((tau.diff(dim=-1) >= 0).all())
        assert float(tau.min()) >= 0 and float(tau.max()) <= 1
        assert torch.equal(tau[0, ref % 3], grid)
    assert torch.equal(imf_robust(images), imf_robust(images, reference=1))
    one = imf_robust(images[:, :1])
    assert torch.equal(one[0, 0], grid)


def test_batched_equals_per_stack():
    s = synthetic_stack(batch=3, frames=3, height=32, width=48, moving_objects=2, generator=7)
    m = torch.rand(3, 3, 1, 32, 48, generator=torch.Generator().manual_seed(0)) > 0.1
    hom = torch.eye(3).expand(3, 3, 3, 3).clone()
    hom[:, 0, 0, 2] = torch.tensor([1.0, -2.0, 0.5])
    for mask, h in ((None, None), (m, hom)):
        full = imf_robust(s.images, mask, h, ransac_iterations=200)
        for i in range(3):
            one = imf_robust(s.images[i : i + 1], None if mask is None else mask[i : i + 1],
                             None if h is None else h[i : i + 1], ransac_iterations=200)
            assert torch.allclose(full[i : i + 1], one, atol=1e-6, rtol=0)
    assert imf_robust(s.images[:0]).shape == (0, 3, 3, 256)


def test_deterministic_for_a_generator(stack8):
    images, _ = paste(stack8.images, 0)
    a = imf_robust(images, generator=3)
    assert torch.equal(a, imf_robust(images, generator=3))
    g1, g2 = torch.Generator().manual_seed(9), torch.Generator().manual_seed(9)
    assert torch.equal(imf_robust(images, generator=g1), imf_robust(images, generator=g2))
    torch.manual_seed(0)
    b = imf_robust(images, generator=None)
    torch.manual_seed(0)
    assert torch.equal(b, imf_robust(images, generator=None))


def test_16bit_levels():
    s = synthetic_stack(frames=3, height=48, width=64, bits=16, levels=65536, generator=3)
    images, static = paste(torch.nn.functional.interpolate(s.images[0], size=(H, W), mode="nearest")[None], 0)
    tau = imf_robust(images, levels=65536)
    assert tau.shape == (1, 3, 3, 65536) and bool((tau.diff(dim=-1) >= 0).all())
    tt = true_imf(s, 65536)
    sel = unsaturated(tt) & (level_histograms(images, static, levels=65536) > 0)
    assert int(sel[0, 0].sum()) > 1000
    mx, mean = errors(tau, tt, sel, 0)
    assert mx <= 2 and mean <= 0.3, (mx, mean)


def test_half_precision_runs():
    s = synthetic_stack(frames=3, height=16, width=24, generator=1)
    tau = imf_robust(s.images.half(), ransac_iterations=50)
    assert tau.dtype == torch.float16 and torch.isfinite(tau).all()


def test_module_equals_function_and_input_untouched(stack8):
    images, mask = paste(stack8.images, 2)
    images = images.clone()
    before, mask_before = images.clone(), mask.clone()
    hom = torch.eye(3).expand(1, 3, 3, 3).clone()
    hom_before = hom.clone()
    op = IMFRobust(reference=0, levels=128, ransac_iterations=50, kernel="gaussian")
    cfg = op.get_config()
    assert cfg == {"reference": 0, "levels": 128, "bins": 64, "bandwidth": 0.15, "kernel": "gaussian",
                   "threshold": 0.05, "ransac_iterations": 50, "generator": 0}
    kw = {"reference": 0, "levels": 128, "ransac_iterations": 50, "kernel": "gaussian"}
    assert torch.equal(op(images), imf_robust(images, **kw))
    assert torch.equal(op(images, mask, hom), imf_robust(images, mask, hom, **kw))
    assert torch.equal(images, before) and torch.equal(mask, mask_before) and torch.equal(hom, hom_before)
    assert "ransac_iterations=50" in repr(op) and op.op_name == "imf.robust"


def test_pipeline_step_with_homography():
    from torchhdr.pipeline import Pipeline

    cfg = {"version": 1, "inputs": ["images", "homography"], "outputs": ["imf"],
           "steps": [{"op": "imf.robust", "args": {"ransac_iterations": 50}}]}
    pipe = Pipeline.from_config(cfg)
    assert Pipeline.from_config(pipe.to_config()).to_config() == pipe.to_config()
    s = synthetic_stack(frames=3, height=16, width=24, generator=4)
    hom = torch.eye(3).expand(1, 3, 3, 3).clone()
    out = pipe({"images": s.images, "homography": hom})
    assert torch.equal(out["imf"], imf_robust(s.images, homography=hom, ransac_iterations=50))


def test_bad_inputs():
    x = torch.rand(1, 3, 3, 8, 8)
    with pytest.raises(ShapeError, match=r"expected a 5-D tensor"):
        imf_robust(x[0])
    with pytest.raises(DTypeError, match=r"floating-point"):
        imf_robust((x * 255).to(torch.int16))  # (uint8 codes are taken)
    with pytest.raises(ValueRangeError, match=r"<= 1"):
        imf_robust(x * 2)
    with pytest.raises(ShapeError, match=r"mask: expected a shape broadcastable"):
        imf_robust(x, torch.ones(1, 2, 1, 8, 8, dtype=torch.bool))
    with pytest.raises(DTypeError, match=r"mask: expected a bool tensor"):
        imf_robust(x, torch.ones(1, 3, 1, 8, 8))
    with pytest.raises(ShapeError, match=r"homography: expected \(B, N, 3, 3\) = \(1, 3, 3, 3\), got \(1, 3, 2, 3\)"):
        imf_robust(x, homography=torch.rand(1, 3, 2, 3))
    with pytest.raises(ShapeError, match=r"homography: expected \(B, N, 3, 3\)"):
        imf_robust(x, homography=torch.eye(3))
    with pytest.raises(DTypeError, match=r"homography: expected a floating-point"):
        imf_robust(x, homography=torch.eye(3, dtype=torch.long).expand(1, 3, 3, 3))
    bad_h = torch.eye(3).expand(1, 3, 3, 3).clone()
    bad_h[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueRangeError, match=r"homography: expected finite"):
        imf_robust(x, homography=bad_h)
    for kwargs, msg in (
        ({"bandwidth": 0.0}, r"bandwidth: expected a finite number > 0"),
        ({"bandwidth": 1.5}, r"bandwidth: expected a number in \(0, 1\]"),
        ({"threshold": -0.1}, r"threshold: expected a finite number > 0"),
        ({"threshold": 1.0}, r"threshold: expected a number in \(0, 1\)"),
        ({"bins": 1}, r"bins: expected an int >= 2"),
        ({"bins": 300}, r"bins: expected an int <= 256"),
        ({"ransac_iterations": 0}, r"ransac_iterations: expected an int >= 1"),
        ({"levels": 1}, r"levels: expected an int >= 2"),
        ({"kernel": "epanechnikov"}, r"kernel: expected one of"),
        ({"reference": 3}, r"reference: expected an int <= 2, got 3"),
        ({"reference": "mid"}, r"reference: expected an int frame index or None, got 'mid'"),
        ({"generator": "seed"}, r"generator: expected a torch.Generator, an int seed >= 0 or None"),
        ({"generator": -1}, r"generator: expected a torch.Generator, an int seed >= 0 or None"),
    ):
        with pytest.raises(ConfigError, match=msg):
            imf_robust(x, **kwargs)
        if kwargs != {"reference": 3}:  # the module cannot know N: that one is checked at call time
            with pytest.raises(ConfigError, match=msg):
                IMFRobust(**kwargs)
    with pytest.raises(ShapeError, match=r"x, y: expected one shape"):
        ransac_monotone_spline(torch.rand(4), torch.rand(5))
    with pytest.raises(ShapeError, match=r"weights: expected shape"):
        ransac_monotone_spline(torch.rand(4), torch.rand(4), weights=torch.rand(3))
    with pytest.raises(ValueRangeError, match=r"y: expected values <= 1"):
        ransac_monotone_spline(torch.rand(4), torch.rand(4) + 1.5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a second device")
def test_cuda_equals_cpu(stack8):
    images, _ = paste(stack8.images, 0)
    cpu = imf_robust(images)
    gpu = imf_robust(images.cuda())
    assert torch.allclose(gpu.cpu(), cpu, atol=1e-5)


def test_real_static_stack_like_histogram(data_dir):
    """frobisher_001 (3 JPEG, 1/8, 1, 8 s, nearly static): the robust IMFs map the frames as well as imf_histogram."""
    import numpy as np
    from PIL import Image

    from torchhdr.imf import apply_imf

    from ..conftest import need

    folder = need(data_dir / "stacks" / "frobisher_001")
    u8 = np.stack([np.asarray(Image.open(f).convert("RGB")) for f in sorted(folder.glob("*.jpg"))])
    x = torch.from_numpy(u8).permute(0, 3, 1, 2).float().div(255)[None]
    robust, plain = apply_imf(imf_robust(x), x), apply_imf(imf_histogram(x), x)
    ref = x[:, 1]
    for n in (0, 2):
        ok = (x[:, n] >= LO) & (x[:, n] <= HI) & (ref >= LO) & (ref <= HI)
        err = float((robust[:, n] - ref).abs()[ok].mean()) * 255
        err_plain = float((plain[:, n] - ref).abs()[ok].mean()) * 255
        # measured: 2.88/255 (1/8 s frame) and 1.33/255 (8 s frame), histogram specification 2.89 and 1.32
        assert err <= 4 and err <= err_plain + 0.2, (n, err, err_plain)
