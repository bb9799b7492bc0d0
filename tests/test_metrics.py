"""torchhdr.metrics against hand-computed values (DESIGN.md section 7 definitions)."""

from __future__ import annotations

import math

import kornia
import numpy as np
import pytest
import torch

from torchhdr import metrics
from torchhdr.core.errors import ConfigError, DTypeError, ShapeError, ValueRangeError


def _checker(h: int, w: int, **kw) -> torch.Tensor:
    ii, jj = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return (((ii + jj) % 2) * 2 - 1).to(**kw)  # +-1, zero mean


def _tol(dtype):
    return 1e-4 if dtype == torch.float32 else 1e-9


# ---------------------------------------------------------------- scale_to_reference


def test_scale_to_reference_known(device, dtype):
    ref = torch.rand(3, 2, 5, 6, generator=torch.Generator().manual_seed(0), dtype=dtype).to(device) + 0.1
    factors = torch.tensor([4.0, 0.5, 10.0], dtype=dtype, device=device)
    s = metrics.scale_to_reference(ref * factors.view(-1, 1, 1, 1), ref)
    assert s.shape == (3,) and s.dtype == dtype and s.device.type == device.type
    torch.testing.assert_close(s, 1.0 / factors, rtol=_tol(dtype), atol=0)


def test_scale_to_reference_hand_value_and_mask():
    ref = torch.tensor([1.0, 2.0, 3.0, 100.0]).view(1, 1, 2, 2)
    est = torch.tensor([2.0, 2.0, 2.0, 0.0]).view(1, 1, 2, 2)
    # s = sum(e r) / sum(e e) = (2 + 4 + 6) / 12 = 1
    assert metrics.scale_to_reference(est, ref).item() == pytest.approx(1.0)
    mask = torch.tensor([True, True, False, False]).view(1, 1, 2, 2)
    # only the first two pixels: (2 + 4) / 8 = 0.75
    assert metrics.scale_to_reference(est, ref, mask).item() == pytest.approx(0.75)


# ---------------------------------------------------------------- PSNR-L / PSNR-mu


def test_psnr_l_checkerboard_hand_value(device, dtype):
    # r = 1, e = 1 + d * (+-1): s = 1 / (1 + d^2), mse = d^2 / (1 + d^2)  => PSNR = 10 log10((1 + d^2) / d^2)
    d = 0.1
    ref = torch.ones(2, 3, 4, 6, dtype=dtype, device=device)
    est = ref + d * _checker(4, 6, dtype=dtype, device=device)
    expected = 10 * math.log10((1 + d * d) / (d * d))
    out = metrics.psnr_l(est, ref)
    assert out.shape == (2,)
    torch.testing.assert_close(out, torch.full_like(out, expected), rtol=_tol(dtype), atol=_tol(dtype))


def test_psnr_mu_checkerboard_hand_value(device, dtype):
    d, mu = 0.1, 5000.0
    ref = torch.ones(1, 1, 4, 6, dtype=dtype, device=device)
    est = ref + d * _checker(4, 6, dtype=dtype, device=device)
    s = 1.0 / (1 + d * d)

    def t(x):
        return math.log(1 + mu * x) / math.log(1 + mu)

    mse = 0.5 * ((t(s * (1 + d)) - 1) ** 2 + (t(s * (1 - d)) - 1) ** 2)
    expected = -10 * math.log10(mse)
    out = metrics.psnr_mu(est, ref)
    assert out.item() == pytest.approx(expected, rel=_tol(dtype))


def test_psnr_mu_definition_general(dtype):
    g = torch.Generator().manual_seed(3)
    ref = (torch.rand(2, 3, 8, 8, generator=g, dtype=dtype) ** 4) * 50
    est = ref * (1 + 0.05 * torch.randn(2, 3, 8, 8, generator=g, dtype=dtype)).clamp_min(0)
    out = metrics.psnr_mu(est, ref, mu=5000.0)
    # numpy reference of DESIGN.md section 7
    for b in range(2):
        e, r = est[b].double().numpy(), ref[b].double().numpy()
        s = (e * r).sum() / (e * e).sum()
        m = r.max()
        te = np.log1p(5000 * s * e / m) / np.log1p(5000)
        tr = np.log1p(5000 * r / m) / np.log1p(5000)
        assert out[b].item() == pytest.approx(-10 * np.log10(((te - tr) ** 2).mean()), rel=_tol(dtype))
    # mu -> 0: the mu-law becomes the identity and PSNR-mu -> PSNR-L
    assert metrics.psnr_mu(est, ref, mu=1e-7).double() == pytest.approx(metrics.psnr_l(est, ref).double(), rel=1e-3)


def test_psnr_scale_invariance_and_exact_match(dtype):
    g = torch.Generator().manual_seed(4)
    ref = torch.rand(2, 3, 8, 8, generator=g, dtype=dtype) * 10 + 0.01
    est = ref + 0.1 * torch.rand(2, 3, 8, 8, generator=g, dtype=dtype)
    for fn in (metrics.psnr_l, metrics.psnr_mu):
        base = fn(est, ref)
        torch.testing.assert_close(fn(est * 37.0, ref), base, rtol=1e-3, atol=1e-3)
        torch.testing.assert_close(fn(est * 2.0, ref * 2.0), base, rtol=1e-3, atol=1e-3)
        exact = fn(ref * 2.0, ref)  # equal up to scale: infinite (or >100 dB after rounding)
        assert bool((exact > 100).all()), exact


def test_psnr_mask_equals_crop(dtype):
    g = torch.Generator().manual_seed(5)
    ref = torch.rand(1, 3, 8, 8, generator=g, dtype=dtype) + 0.05
    est = ref * (1 + 0.1 * torch.rand(1, 3, 8, 8, generator=g, dtype=dtype))
    est_garbage = est.clone()
    est_garbage[..., 4:] = 1000.0
    ref_inf = ref.clone()
    ref_inf[..., 4:] = float("inf")
    mask = torch.zeros(1, 1, 8, 8, dtype=torch.bool)
    mask[..., :4] = True
    for fn in (metrics.psnr_l, metrics.psnr_mu, metrics.log_radiance_rmse):
        crop = fn(est[..., :4].contiguous(), ref[..., :4].contiguous())
        torch.testing.assert_close(fn(est_garbage, ref, mask=mask), crop)
        # non-finite reference pixels are ignored (as if masked out)
        torch.testing.assert_close(fn(est, ref_inf), crop)


def test_psnr_batched_equals_per_item(dtype):
    g = torch.Generator().manual_seed(6)
    ref = torch.rand(3, 3, 8, 8, generator=g, dtype=dtype) * torch.tensor([1.0, 5.0, 0.2], dtype=dtype).view(3, 1, 1, 1)
    est = ref + 0.05 * torch.rand(3, 3, 8, 8, generator=g, dtype=dtype)
    for fn in (metrics.psnr_l, metrics.psnr_mu, metrics.log_radiance_rmse, metrics.scale_to_reference, metrics.ssim):
        whole = fn(est, ref)
        parts = torch.cat([fn(est[i : i + 1], ref[i : i + 1]) for i in range(3)])
        torch.testing.assert_close(whole, parts)


# ---------------------------------------------------------------- log radiance RMSE


def test_log_radiance_rmse_hand_value(device, dtype):
    ref = torch.full((1, 1, 4, 6), 3.0, dtype=dtype, device=device)
    factor = torch.where(_checker(4, 6, dtype=dtype, device=device) > 0, 2.0, 0.5)
    est = ref * factor
    s = (2.0 + 0.5) / (4.0 + 0.25)  # LS scale of factors 2 / 0.5 on a constant
    expected = math.sqrt(0.5 * (math.log2(2 * s) ** 2 + math.log2(0.5 * s) ** 2))
    assert metrics.log_radiance_rmse(est, ref).item() == pytest.approx(expected, rel=_tol(dtype))
    # pure scaling is free
    assert metrics.log_radiance_rmse(ref * 9.0, ref).item() == pytest.approx(0.0, abs=1e-5)


def test_log_radiance_rmse_invalid_reference_and_zero_estimate():
    ref = torch.tensor([1.0, 2.0, 4.0, 0.0]).view(1, 1, 2, 2)  # last pixel invalid (0)
    est = torch.tensor([1.0, 2.0, 4.0, 123.0]).view(1, 1, 2, 2)
    mask = torch.tensor([True, True, True, False]).view(1, 1, 2, 2)
    # valid pixels are exactly matched; pixel 4 does not count (also not in the LS scale)
    assert metrics.log_radiance_rmse(est, ref).item() == pytest.approx(0.0, abs=1e-6)
    assert metrics.log_radiance_rmse(est, ref).item() == pytest.approx(metrics.log_radiance_rmse(est, ref, mask).item())
    # a zero estimate is floored at 2^-24 x the largest valid reference value (4): error log2(2^-22 / 2) = -23
    # stops at one pixel of four; LS scale s = (4 + 16 + 1) / (4 + 16 + 1) = 1  ->  RMSE = sqrt(23^2 / 4) = 11.5
    ref3 = torch.tensor([2.0, 2.0, 4.0, 1.0]).view(1, 1, 2, 2)
    est3 = torch.tensor([0.0, 2.0, 4.0, 1.0]).view(1, 1, 2, 2)
    assert metrics.log_radiance_rmse(est3, ref3).item() == pytest.approx(11.5, rel=1e-6)


# ---------------------------------------------------------------- SSIM


def test_ssim_matches_kornia_and_identity(device, dtype):
    g = torch.Generator().manual_seed(7)
    x = torch.rand(2, 3, 24, 24, generator=g, dtype=dtype).to(device)
    y = (x + 0.1 * torch.randn(2, 3, 24, 24, generator=g, dtype=dtype).to(device)).clamp(0, 1)
    torch.testing.assert_close(metrics.ssim(x, x), torch.ones(2, dtype=dtype, device=device), rtol=0, atol=1e-5)
    expected = kornia.metrics.ssim(x, y, 11).mean(dim=(1, 2, 3))
    torch.testing.assert_close(metrics.ssim(x, y), expected)
    assert bool((metrics.ssim(x, y) < 0.98).all())  # noise lowers SSIM below the identity value 1
    mask = torch.zeros(2, 1, 24, 24, dtype=torch.bool, device=device)
    mask[..., :12] = True
    smap = kornia.metrics.ssim(x, y, 11)
    torch.testing.assert_close(metrics.ssim(x, y, mask=mask), smap[..., :12].mean(dim=(1, 2, 3)))


def test_ssim_bad_window():
    x = torch.rand(1, 1, 16, 16)
    with pytest.raises(ConfigError, match="window_size"):
        metrics.ssim(x, x, window_size=4)


# ---------------------------------------------------------------- inverse CRF RMSE


def test_inverse_crf_rmse_scaled_curve_is_zero(device, dtype):
    z = torch.linspace(0, 1, 256, dtype=dtype, device=device)
    truth = torch.stack([z**2.2, z**1.8, z]).unsqueeze(0).expand(2, 3, 256)
    est = truth * torch.tensor([3.0, 0.01, 250.0], dtype=dtype, device=device).view(1, 3, 1)
    out = metrics.inverse_crf_rmse(est, truth)
    assert out.shape == (2,)
    assert bool((out < (1e-6 if dtype == torch.float32 else 1e-12)).all()), out


def test_inverse_crf_rmse_hand_value(dtype):
    z = torch.linspace(0, 1, 256, dtype=torch.float64)
    est_np, tru_np = (z**2).numpy(), (2 * z).numpy()  # truth normalised -> z
    t = tru_np / tru_np[-1]
    s = (est_np * t).sum() / (est_np * est_np).sum()
    rmse_a = np.sqrt(((s * est_np - t) ** 2).mean())
    est = torch.stack([z**2, z]).to(dtype)  # channel 2 exact
    truth = torch.stack([2 * z, z]).to(dtype)
    out = metrics.inverse_crf_rmse(est, truth)
    assert out.shape == (1,)
    assert out.item() == pytest.approx(0.5 * (rmse_a + 0.0), rel=1e-5)
    assert rmse_a > 0.05  # the case is not trivial


def test_inverse_crf_rmse_resamples_levels():
    z256 = torch.linspace(0, 1, 256, dtype=torch.float64)
    z1024 = torch.linspace(0, 1, 1024, dtype=torch.float64)
    est = (5 * z256**2.2).expand(3, 256)
    truth = (z1024**2.2).expand(1, 3, 1024)
    out = metrics.inverse_crf_rmse(est, truth)
    assert out.shape == (1,)
    assert out.item() < 1e-4  # only linear-interpolation error between 256 levels
    assert metrics.inverse_crf_rmse((z256**1.5).expand(3, 256), truth).item() > 0.05


def test_inverse_crf_rmse_errors():
    z = torch.linspace(0, 1, 16)
    with pytest.raises(ShapeError, match="broadcastable"):
        metrics.inverse_crf_rmse(z.expand(2, 3, 16), z.expand(3, 3, 16))
    with pytest.raises(ShapeError, match=r"\(B, C, L\) or \(C, L\)"):
        metrics.inverse_crf_rmse(z, z)
    with pytest.raises(ValueRangeError, match="g\\(1\\)"):
        metrics.inverse_crf_rmse(z.expand(1, 16), torch.zeros(1, 16))
    bad = z.expand(1, 16).clone()
    bad[0, 3] = float("nan")
    with pytest.raises(ValueRangeError, match="estimate: expected finite"):
        metrics.inverse_crf_rmse(bad, z.expand(1, 16))


# ---------------------------------------------------------------- flow EPE


def test_flow_epe_constant_offset(device, dtype):
    truth = torch.randn(2, 2, 6, 7, generator=torch.Generator().manual_seed(8), dtype=dtype).to(device)
    offset = torch.tensor([3.0, -4.0], dtype=dtype, device=device).view(1, 2, 1, 1)
    out = metrics.flow_epe(truth + offset, truth)
    torch.testing.assert_close(out, torch.full((2,), 5.0, dtype=dtype, device=device))
    # mask: only pixels with error 1 counted
    flow = truth.clone()
    flow[:, 0, :, :3] += 1.0
    flow[:, 0, :, 3:] += 10.0
    mask = torch.zeros(2, 1, 6, 7, dtype=torch.bool, device=device)
    mask[..., :3] = True
    torch.testing.assert_close(metrics.flow_epe(flow, truth, mask), torch.ones(2, dtype=dtype, device=device))
    # non-finite truth (e.g. occluded) is ignored
    t_inf = truth.clone()
    t_inf[:, 1, :, 3:] = float("nan")
    torch.testing.assert_close(metrics.flow_epe(flow, t_inf), torch.ones(2, dtype=dtype, device=device))


def test_flow_epe_bad_channels():
    with pytest.raises(ShapeError, match="2 channels"):
        metrics.flow_epe(torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 4))


# ---------------------------------------------------------------- errors and purity


@pytest.mark.parametrize("fn", [metrics.psnr_l, metrics.psnr_mu, metrics.log_radiance_rmse, metrics.ssim,
                                metrics.scale_to_reference])
def test_image_metric_errors(fn):
    x = torch.rand(1, 3, 8, 8) + 0.1
    with pytest.raises(ShapeError, match="same shape"):
        fn(x, x[..., :4])
    with pytest.raises(ShapeError, match="4-D"):
        fn(x[0], x[0])
    with pytest.raises(DTypeError, match="floating-point"):
        fn((x * 100).long(), x)
    bad = x.clone()
    bad[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueRangeError, match="estimate: expected finite"):
        fn(bad, x)
    with pytest.raises(DTypeError, match="bool"):
        fn(x, x, mask=torch.ones(1, 1, 8, 8))
    with pytest.raises(ShapeError, match="broadcastable"):
        fn(x, x, mask=torch.ones(1, 2, 8, 8, dtype=torch.bool))
    with pytest.raises(ValueRangeError, match="at least one valid pixel"):
        fn(x, x, mask=torch.zeros(1, 1, 8, 8, dtype=torch.bool))


def test_psnr_mu_bad_mu():
    x = torch.rand(1, 1, 4, 4)
    with pytest.raises(ConfigError, match="mu"):
        metrics.psnr_mu(x, x, mu=-1.0)


def test_inputs_not_modified():
    g = torch.Generator().manual_seed(9)
    est, ref = torch.rand(2, 3, 8, 8, generator=g), torch.rand(2, 3, 8, 8, generator=g) + 0.1
    mask = torch.rand(2, 1, 8, 8, generator=g) > 0.3
    copies = [t.clone() for t in (est, ref, mask)]
    for fn in (metrics.psnr_l, metrics.psnr_mu, metrics.log_radiance_rmse, metrics.ssim, metrics.scale_to_reference):
        fn(est, ref, mask=mask)
    metrics.inverse_crf_rmse(est[:, :, 0], ref[:, :, 0])
    metrics.flow_epe(est[:, :2], ref[:, :2], mask)
    for a, b in zip((est, ref, mask), copies):
        assert torch.equal(a, b)
