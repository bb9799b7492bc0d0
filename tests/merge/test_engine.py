"""Behaviour shared by merge_debevec and merge_linear (the engine in torchhdr/merge/_engine.py)."""

from __future__ import annotations

import pytest
import torch

from torchhdr.calibration.response import apply_response
from torchhdr.core.checks import value_checks
from torchhdr.core.errors import (
    ConfigError,
    DTypeError,
    ExposureError,
    ShapeError,
    ValueRangeError,
)
from torchhdr.merge import (
    _engine,
    merge_debevec,
    merge_linear,
    weights_hat,
    weights_opencv,
)

from ._synth import gamma_lut, log_uniform, make_stack

MERGES = {"debevec": merge_debevec, "linear": merge_linear}


def naive_merge(images, exposure, lut, *, weights="hat", weight_mode="channel", log_domain=True, mask=None):
    """Eq. 3.14 on full (B, N, C, H, W) tensors, straight from the definitions (no fallback)."""
    v = apply_response(lut, images) / exposure[:, :, None, None, None]
    wc = weights_hat(images) if weights == "hat" else weights_opencv(images)
    if mask is not None:
        wc = wc * mask
    w = wc.mean(dim=2, keepdim=True) if weight_mode == "mean" else wc
    if log_domain:
        return torch.exp((w * torch.log(v)).sum(1) / w.sum(1))
    return (w * v).sum(1) / w.sum(1)


def random_stack(b=2, n=3, c=3, h=5, w=7, *, dtype=torch.float64, device="cpu", seed=0, lo=0.02, hi=0.98):
    gen = torch.Generator().manual_seed(seed)
    images = (lo + (hi - lo) * torch.rand(b, n, c, h, w, generator=gen, dtype=torch.float64)).to(dtype)
    exposure = log_uniform((b, n), 1e-3, 1.0, gen, dtype)
    lut = gamma_lut(64, 2.2, channels=c, g0=1e-3, dtype=dtype)
    return images.to(device), exposure.to(device), lut.to(device)


@pytest.mark.parametrize("kind", MERGES)
@pytest.mark.parametrize("weights", ["hat", "opencv"])
@pytest.mark.parametrize("weight_mode", ["channel", "mean"])
def test_matches_direct_formula(kind, weights, weight_mode, dtype, device):
    images, exposure, lut = random_stack(dtype=dtype, device=device)
    rad, valid = MERGES[kind](images, exposure, lut, weights=weights, weight_mode=weight_mode)
    ref = naive_merge(images.double(), exposure.double(), lut.double(), weights=weights, weight_mode=weight_mode,
                      log_domain=kind == "debevec")
    assert rad.dtype == dtype and rad.shape == (2, 3, 5, 7) and valid.shape == (2, 1, 5, 7)
    assert valid.dtype == torch.bool and bool(valid.all())
    tol = 1e-10 if dtype == torch.float64 else 2e-5
    torch.testing.assert_close(rad.double(), ref, rtol=tol, atol=0)


@pytest.mark.parametrize("kind", MERGES)
def test_known_radiance_unquantized_is_recovered(kind, dtype, device, generator):
    """Continuous pixel values through a known response: the merge returns the radiance up to LUT interpolation.

    Measured: max relative error 1.0e-5 (float32 and float64 alike: it is the error of interpolating z^2.2 linearly
    between 4096 levels, not rounding).
    """
    truth = log_uniform((1, 3, 16, 16), 1e-4, 0.8, generator, dtype).to(device)
    times = torch.tensor([[1.0, 4.0, 16.0, 64.0]], dtype=dtype, device=device)
    images = make_stack(truth, times, quantize=False)
    lut = gamma_lut(4096, 2.2, dtype=dtype, device=device)
    rad, valid = MERGES[kind](images, times, lut)
    assert bool(valid.all())
    rel = ((rad - truth).abs() / truth).max()
    assert float(rel) < 5e-5, float(rel)


@pytest.mark.parametrize("kind", MERGES)
@pytest.mark.parametrize("weights", ["hat", "opencv"])
def test_known_radiance_8bit_psnr(kind, weights, generator):
    """8-bit stack of a known radiance: error is at the level of the quantisation, measured as PSNR-L and log RMSE.

    Measured (float64, 4 frames 2 stops apart, 64x64x3, log-uniform radiance over 3.9 decades, seed 1234): PSNR-L
    61.7 dB and log-radiance RMSE 0.0096 for both merges and both weightings (the darkest pixels, z ~ 0.1 in the
    longest frame, dominate); the single middle frame alone has log RMSE 0.74.
    """
    truth = log_uniform((1, 3, 64, 64), 1e-4, 0.8, generator)
    times = torch.tensor([[1.0, 4.0, 16.0, 64.0]], dtype=torch.float64)
    images = make_stack(truth, times, quantize=True)
    lut = gamma_lut(256, 2.2)
    rad, valid = MERGES[kind](images, times, lut, weights=weights)
    assert bool(valid.all())
    mse = ((rad - truth) / truth.max()).pow(2).mean()
    psnr = float(10 * torch.log10(1 / mse))
    log_rmse = float((rad.log() - truth.log()).pow(2).mean().sqrt())
    assert psnr > 55.0, psnr
    assert log_rmse < 0.015, log_rmse
    # an 8-bit single frame is far worse: the merge really combines frames
    single, _ = MERGES[kind](images[:, 2:3], times[:, 2:3], lut, weights=weights)
    assert float((single.clamp_min(1e-12).log() - truth.log()).pow(2).mean().sqrt()) > 5 * log_rmse


@pytest.mark.parametrize("kind", MERGES)
@pytest.mark.parametrize("weights", ["hat", "opencv"])
@pytest.mark.parametrize("weight_mode", ["channel", "mean"])
def test_all_saturated_and_all_black_fall_back(kind, weights, weight_mode, device):
    """Saturated pixels take g(Z)/t of the shortest frame, black pixels of the longest; valid is False there."""
    images, exposure, lut = random_stack(b=2, n=4, h=3, w=4, device=device)
    exposure = torch.tensor([[0.5, 0.01, 2.0, 0.1], [3.0, 0.2, 0.05, 1.0]], dtype=torch.float64, device=device)
    images[:, :, :, 0, 0] = 1.0  # saturated in every frame
    images[:, :, :, 1, 1] = 0.0  # black in every frame
    rad, valid = MERGES[kind](images, exposure, lut, weights=weights, weight_mode=weight_mode)
    g = lut  # (C, L)
    t_min, t_max = exposure.min(dim=1).values, exposure.max(dim=1).values
    for bi in range(2):
        torch.testing.assert_close(rad[bi, :, 0, 0], g[:, -1] / t_min[bi])
        torch.testing.assert_close(rad[bi, :, 1, 1], g[:, 0] / t_max[bi])
    assert not bool(valid[:, 0, 0, 0].any()) and not bool(valid[:, 0, 1, 1].any())
    expect = torch.ones_like(valid)
    expect[:, :, 0, 0] = expect[:, :, 1, 1] = False
    assert torch.equal(valid, expect)
    assert bool(torch.isfinite(rad).all()) and bool((rad >= 0).all())


@pytest.mark.parametrize("kind", MERGES)
@pytest.mark.parametrize("weight_mode", ["channel", "mean"])
def test_single_channel_clipping(kind, weight_mode):
    """Red clipped in every frame, green/blue fine: red falls back, green/blue are estimated, pixel invalid."""
    images, exposure, lut = random_stack(b=1, n=3, h=2, w=2)
    images[0, :, 0, 0, 0] = 1.0
    rad, valid = MERGES[kind](images, exposure, lut, weight_mode=weight_mode)
    ref = naive_merge(images, exposure, lut, weight_mode=weight_mode, log_domain=kind == "debevec")
    torch.testing.assert_close(rad[0, 0, 0, 0], lut[0, -1] / exposure.min())
    torch.testing.assert_close(rad[0, 1:, 0, 0], ref[0, 1:, 0, 0])
    assert not bool(valid[0, 0, 0, 0]) and int(valid.sum()) == 3
    if weight_mode == "mean":  # shared weights without the per-channel test average the clipped red values ...
        assert float(ref[0, 0, 0, 0]) < 0.9 * float(rad[0, 0, 0, 0])
    else:  # ... and per-channel weights without a fallback divide 0 by 0
        assert bool(torch.isnan(ref[0, 0, 0, 0]))


@pytest.mark.parametrize("kind", MERGES)
@pytest.mark.parametrize("weight_mode", ["channel", "mean"])
def test_mask_excludes_frames(kind, weight_mode, device):
    images, exposure, lut = random_stack(b=2, n=3, h=4, w=6, device=device)
    mask = torch.ones(2, 3, 1, 4, 6, dtype=torch.bool, device=device)
    mask[:, 1, :, :2] = False  # frame 1 excluded in the first two rows
    mask[:, :, :, 3, 5] = False  # every frame excluded at one pixel
    images[:, 1, :, :2] = 1.0  # ... where frame 1 is garbage (e.g. a ghost)
    rad, valid = MERGES[kind](images, exposure, lut, mask, weight_mode=weight_mode)
    keep = [0, 2]
    rad_drop, _ = MERGES[kind](images[:, keep], exposure[:, keep], lut, weight_mode=weight_mode)
    rad_all, _ = MERGES[kind](images, exposure, lut, weight_mode=weight_mode)
    torch.testing.assert_close(rad[:, :, :2], rad_drop[:, :, :2])
    torch.testing.assert_close(rad[:, :, 2, :], rad_all[:, :, 2, :])
    assert not bool(valid[:, 0, 3, 5].any()) and int((~valid).sum()) == 2
    assert bool(torch.isfinite(rad).all())
    # a 4-D (B, 1, H, W) mask applies to every frame
    m4 = torch.ones(2, 1, 4, 6, dtype=torch.bool, device=device)
    m4[:, :, 0, 0] = False
    _, valid4 = MERGES[kind](images, exposure, lut, m4, weight_mode=weight_mode)
    assert not bool(valid4[:, 0, 0, 0].any()) and int((~valid4).sum()) == 2


@pytest.mark.parametrize("kind", MERGES)
def test_batched_equals_per_item(kind, dtype, device):
    images, exposure, lut = random_stack(b=3, n=4, dtype=dtype, device=device, seed=3)
    luts = torch.stack([lut, lut.pow(1.1), lut * 2])  # (B, C, L): a different response per stack
    images[1, :, :, 0, 0] = 1.0
    rad, valid = MERGES[kind](images, exposure, luts, weights="opencv", weight_mode="mean")
    for i in range(3):
        r_i, v_i = MERGES[kind](images[i : i + 1], exposure[i : i + 1], luts[i], weights="opencv", weight_mode="mean")
        torch.testing.assert_close(rad[i : i + 1], r_i, rtol=1e-6 if dtype == torch.float32 else 1e-12, atol=0)
        assert torch.equal(valid[i : i + 1], v_i)


@pytest.mark.parametrize("kind", MERGES)
def test_block_seams_do_not_matter(kind, monkeypatch):
    images, exposure, lut = random_stack(b=2, n=3, h=9, w=5)
    images[:, :, :, 4, 2] = 1.0
    ref = MERGES[kind](images, exposure, lut)
    monkeypatch.setattr(_engine, "_CPU_BLOCK", 2 * 3 * 5 * 2)  # two rows per block and thread: several blocks
    out = MERGES[kind](images, exposure, lut)
    torch.testing.assert_close(out[0], ref[0], rtol=0, atol=0)
    assert torch.equal(out[1], ref[1])


@pytest.mark.parametrize("kind", MERGES)
def test_extreme_exposures_and_levels_stay_finite(kind):
    gen = torch.Generator().manual_seed(5)
    images = torch.rand(1, 2, 3, 8, 8, generator=gen)
    images[..., 0, :] = 0.0
    images[..., 1, :] = 1.0
    exposure = torch.tensor([[1e-7, 1e7]])
    lut = gamma_lut(256, 2.2, dtype=torch.float32)  # g(0) = 0: log g(0) must not poison the sums
    rad, valid = MERGES[kind](images, exposure, lut)
    assert bool(torch.isfinite(rad).all()) and bool((rad >= 0).all())
    assert not bool(valid[..., 0, :].any()) and not bool(valid[..., 1, :].any())


@pytest.mark.parametrize("kind", MERGES)
def test_half_precision_accumulates_in_float32(kind):
    images, exposure, lut = random_stack(b=1, n=3, h=6, w=6, dtype=torch.float32)
    rad16, valid16 = MERGES[kind](images.half(), exposure, lut)
    rad32, _ = MERGES[kind](images.half().float(), exposure, lut)
    assert rad16.dtype == torch.float16 and bool(torch.isfinite(rad16).all()) and bool(valid16.all())
    torch.testing.assert_close(rad16.float(), rad32, rtol=1e-3, atol=0)
    # radiance beyond float16's range saturates at its maximum instead of becoming Inf
    big, _ = MERGES[kind](images.half(), exposure * 1e-6, lut)
    assert bool(torch.isfinite(big).all()) and float(big.max()) >= 0.99 * torch.finfo(torch.float16).max


@pytest.mark.parametrize("kind", MERGES)
def test_empty_batch_and_single_frame(kind):
    images, exposure, lut = random_stack(b=2, n=1)
    rad, valid = MERGES[kind](images[:0], exposure[:0], lut)
    assert rad.shape == (0, 3, 5, 7) and valid.shape == (0, 1, 5, 7)
    rad1, valid1 = MERGES[kind](images, exposure, lut)
    torch.testing.assert_close(rad1, apply_response(lut, images[:, 0]) / exposure[:, :1, None, None])
    assert bool(valid1.all())


@pytest.mark.parametrize("kind", MERGES)
def test_inputs_not_modified_and_layouts(kind):
    images, exposure, lut = random_stack()
    mask = torch.rand(2, 3, 1, 5, 7, generator=torch.Generator().manual_seed(1)) > 0.3
    before = [t.clone() for t in (images, exposure, lut, mask)]
    rad, valid = MERGES[kind](images, exposure, lut, mask)
    for a, b in zip((images, exposure, lut, mask), before):
        assert torch.equal(a, b)
    # a channels-last (permuted) stack gives the same result
    perm = images.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
    assert not perm.is_contiguous()
    rad_p, valid_p = MERGES[kind](perm, exposure, lut, mask)
    torch.testing.assert_close(rad_p, rad, rtol=0, atol=0)
    assert torch.equal(valid_p, valid)
    # value checks switched off: same result (inputs are then clamped to [0, 1] inside)
    with value_checks(False):
        rad_nc, _ = MERGES[kind](images, exposure, lut, mask)
    torch.testing.assert_close(rad_nc, rad, rtol=0, atol=0)


def _bad_cases():
    images, exposure, lut = random_stack(b=1, n=3, h=2, w=2)
    nan = images.clone()
    nan[0, 0, 0, 0, 0] = float("nan")
    return [
        ((images[0], exposure, lut), {}, ShapeError, r"images: expected a 5-D tensor \(B, N, C, H, W\)"),
        ((images.to(torch.int16), exposure, lut), {}, DTypeError,
         r"images: expected a floating-point stack in \[0, 1\] or uint8 codes"),
        ((nan, exposure, lut), {}, ValueRangeError, "images: expected finite values, got 1 NaN"),
        ((images * 2, exposure, lut), {}, ValueRangeError, r"images: expected values <= 1.0"),
        ((images, exposure[:, :2], lut), {}, ExposureError, r"expected shape \(B, N\) = \(1, 3\).*got \(1, 2\)"),
        ((images, exposure * torch.tensor([[1.0, 0.0, 1.0]]), lut), {}, ExposureError, "exposure times > 0"),
        ((images, -exposure, lut), {}, ExposureError, "exposure times > 0"),
        ((images, None, lut), {}, ExposureError, "exposure times are required"),
        ((images, exposure, lut[:2]), {}, ShapeError, r"response: expected \(B, C, L\).*got \(1, 2, 64\)"),
        ((images, exposure, lut[:, :1]), {}, ShapeError, r"L >= 2, got \(1, 3, 1\)"),
        ((images, exposure, -lut), {}, ValueRangeError, "response: expected values >= 0.0"),
        ((images, exposure, lut.long()), {}, DTypeError, "response: expected a floating-point tensor"),
        ((images, exposure, lut, torch.ones(1, 3, 1, 2, 2)), {}, DTypeError, "mask: expected a bool tensor"),
        ((images, exposure, lut, torch.ones(1, 2, 1, 2, 2, dtype=torch.bool)), {}, ShapeError,
         r"mask: expected a shape broadcastable to \(1, 3, 3, 2, 2\)"),
        ((images, exposure, lut), {"weights": "tent"}, ConfigError, "weights: expected one of 'hat', 'opencv'"),
        ((images, exposure, lut), {"weight_mode": "max"}, ConfigError,
         "weight_mode: expected one of 'channel', 'mean'"),
    ]


@pytest.mark.parametrize("kind", MERGES)
@pytest.mark.parametrize("case", range(len(_bad_cases())))
def test_bad_inputs_raise_typed_errors(kind, case):
    args, kwargs, err, msg = _bad_cases()[case]
    with pytest.raises(err, match=msg):
        MERGES[kind](*args, **kwargs)


@pytest.mark.parametrize("levels", [256, 64, 1024])
def test_uint8_codes_merge_like_their_float_frames(levels, device):
    """uint8 codes z (8-bit frames as read) merge as the float32 frames z / 255 (the fast path looks the codes up in
    tables made by its own float operations; the other paths convert): every estimator, weighting and mode, a mask,
    per-stack shortest / longest frames with pixels saturated or black in every frame (the fallback), any LUT
    size; equal to float32 rounding (a few ulp), valid flags equal; gradients reach the response through the
    tables."""
    gen = torch.Generator().manual_seed(11)
    z = torch.randint(0, 256, (2, 4, 3, 9, 13), generator=gen, dtype=torch.uint8)
    z[:, :, :, 0, 0] = 255  # saturated in every frame
    z[:, :, :, 1, 1] = 0  # black in every frame
    z[0, :, 0, 2, 2] = 255  # one channel clipped
    exposure = torch.tensor([[0.5, 0.01, 2.0, 0.1], [3.0, 0.2, 0.05, 1.0]])
    lut = gamma_lut(levels, 2.2, channels=3, g0=1e-3, dtype=torch.float32)
    mask = torch.rand(2, 4, 1, 9, 13, generator=gen) > 0.2
    z, exposure, lut, mask = z.to(device), exposure.to(device), lut.to(device), mask.to(device)
    x = z.to(torch.float32) / 255.0
    noise = {"gain": 0.01, "read": 0.002}
    from torchhdr.merge import frame_weights, merge_robertson

    for fn in (merge_debevec, merge_linear, merge_robertson):
        for weights in ("hat", "opencv", "mitsunaga_nayar", "granados"):
            for weight_mode in ("channel", "mean"):
                for m in (None, mask):
                    kw = {"weights": weights, "weight_mode": weight_mode, "noise": noise if weights == "granados"
                          else None}
                    rad_z, valid_z = fn(z, exposure, lut, m, **kw)
                    rad_x, valid_x = fn(x, exposure, lut, m, **kw)
                    assert rad_z.dtype == torch.float32 and torch.equal(valid_z, valid_x), (fn.__name__, kw)
                    torch.testing.assert_close(rad_z, rad_x, rtol=2e-6, atol=0.0)
    assert torch.equal(frame_weights(z, exposure, lut), frame_weights(x, exposure, lut))
    g = lut.clone().requires_grad_(True)
    (gz,) = torch.autograd.grad(merge_debevec(z, exposure, g)[0].sum(), g)
    (gx,) = torch.autograd.grad(merge_debevec(x, exposure, g)[0].sum(), g)
    assert bool(gz.abs().sum() > 0)
    torch.testing.assert_close(gz, gx, rtol=1e-5, atol=1e-6)


def test_sync_free_device_path_equals_the_host_path(monkeypatch):
    """Off the CPU the fast path picks the fallback frames with 0/1 lerps and blends every block (no host sync); on
    CPU it picks them on the host and writes fallback-free blocks directly. Both give the same merge (emulated on
    CPU), for float frames and codes, one or several stacks with different frame orders, saturated pixels."""
    images, exposure, lut = random_stack(b=3, n=4, h=6, w=9, dtype=torch.float32)
    exposure = torch.tensor([[0.5, 0.01, 2.0, 0.1], [3.0, 0.2, 0.05, 1.0], [0.5, 0.01, 2.0, 0.1]])
    images[:, :, :, 0, 0] = 1.0
    images[:, :, :, 1, 1] = 0.0
    codes = images.mul(255.0).round_().to(torch.uint8)
    cases = [(x, e) for x in (images, codes) for e in (exposure, exposure[:1].expand(3, 4).contiguous())]
    cases += [(codes[:1], exposure[:1]), (images[:1, :, :, 2:, 2:], exposure[:1])]  # one stack; no fallback at all
    for kind, fn in MERGES.items():
        for x, e in cases:
            for weights in ("hat", "opencv"):
                host = fn(x, e, lut, weights=weights)
                monkeypatch.setattr(_engine, "_host_syncs_free", lambda device: False)
                device = fn(x, e, lut, weights=weights)
                monkeypatch.undo()
                assert torch.equal(host[0], device[0]) and torch.equal(host[1], device[1]), (kind, weights)
