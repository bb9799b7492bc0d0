"""deghost.sen2012 options beyond the paper: pre-alignment, clipping bounds, weighted / centre votes, fine window."""

from __future__ import annotations

import math

import pytest
import torch

from torchhdr.calibration.response import apply_response
from torchhdr.core.errors import ConfigError
from torchhdr.deghost import DeghostSen2012, deghost_sen2012, sen2012_translation
from torchhdr.deghost.sen2012 import CLIP_EPS, _patch_weights, _vote
from torchhdr.metrics import psnr_mu
from torchhdr.testing import synthetic_stack

#: small, fast settings (48 x 64: three scales 16 -> 48 px)
FAST = {"patch_size": 5, "scales": 3, "min_size": 16, "iterations_coarse": 6, "iterations_fine": 2, "window": 4,
        "window_scales": 1}


def _shaken(shifts, *, moving_objects=3, seed=3, height=48, width=64, device="cpu", dtype=torch.float32):
    """The evaluation protocol's scene (reference saturated on about a quarter of the pixels), frames shaken."""
    return synthetic_stack(batch=1, frames=3, height=height, width=width, stops=2.0, moving_objects=moving_objects,
                           object_scale=1.5, scale=8.0, noise=(0.01, 0.002), bits=8, generator=seed,
                           shifts=torch.tensor([shifts]), dtype=dtype, device=device)


def _saturated_static(s, border=4):
    """Pixels where the reference is saturated, no object moves, away from the shaken border."""
    m = (s.images[:, 1] >= 1.0 - CLIP_EPS).any(1, keepdim=True) & s.masks.all(1)
    m[..., :border, :] = m[..., -border:, :] = False
    m[..., :border] = m[..., -border:] = False
    return m.expand(-1, 3, -1, -1)


# ------------------------------------------------------------------------------------------------ pre-alignment


@pytest.mark.parametrize("shifts", [[[3, -2], [0, 0], [-4, 1]], [[0, 4], [0, 0], [2, 3]]])
def test_translation_recovers_the_shake_despite_moving_objects(shifts, device, dtype):
    s = _shaken(shifts, height=64, width=80, device=device, dtype=dtype)
    est = sen2012_translation(s.images, s.exposure, s.inverse_response.expand(1, 3, -1), reference=1)
    # align_mtb's convention: the shifts that realign the frames, as synthetic_stack records them
    assert est.dtype == torch.long and est.shape == (1, 3, 2)
    assert est.tolist() == [shifts]
    assert torch.equal(est, s.shifts.to(est.device))


def test_translation_zero_for_aligned_frames_and_limits():
    s = _shaken([[0, 0], [0, 0], [0, 0]], seed=1)
    g = s.inverse_response.expand(1, 3, -1)
    assert not bool(sen2012_translation(s.images, s.exposure, g, reference=1).any())
    moved = _shaken([[5, 0], [0, 0], [0, 0]], seed=1)
    assert not bool(sen2012_translation(moved.images, moved.exposure, g, reference=1, max_shift=0).any())
    assert sen2012_translation(moved.images, moved.exposure, g, reference=1, max_shift=2)[0, 0].abs().max() <= 2
    with pytest.raises(ConfigError, match="max_shift"):
        sen2012_translation(s.images, s.exposure, g, reference=1, max_shift=-1)


@pytest.mark.parametrize("seed", [0, 2])
def test_prealign_aligns_saturated_static_regions(seed):
    """Where the reference is saturated only the shaken short frame records the scene; without pre-alignment the
    search tends to keep the frame's own (unshifted) patches there -- a perfect, self-consistent match -- and the
    short frame is synthesised where it was captured. Measured at 48 x 64 (mean abs. error of the aligned short
    frame against the unshaken one inside the saturated static pixels, 8-bit levels): seed 0: 9.4 with, 17.3
    without pre-alignment (31 unaligned); seed 2: 4.6 / 13.5 (23)."""
    s = _shaken([[3, -2], [0, 0], [-4, 1]], moving_objects=0, seed=seed)
    still = _shaken([[0, 0], [0, 0], [0, 0]], moving_objects=0, seed=seed)
    m = _saturated_static(s)[:, 0]
    assert int(m.sum()) > 300
    _, on = deghost_sen2012(s.images, s.exposure, s.inverse_response, **FAST)
    _, off = deghost_sen2012(s.images, s.exposure, s.inverse_response, prealign=None, **FAST)
    err = lambda al: float((al[:, 0] - still.images[:, 0]).abs().mean(1)[m].mean())
    assert err(on) < 0.7 * err(off), (err(on), err(off))
    assert err(on) < 0.5 * err(s.images)


def test_prealign_aligned_frames_stay_in_the_reference_grid():
    """The aligned stack is in the reference's grid: with pre-alignment the shaken static frames come back
    unshifted (compared with the unshaken stack, inside the frame)."""
    shifts = [[2, 1], [0, 0], [-1, 2]]
    s = _shaken(shifts, moving_objects=0, seed=2)
    still = _shaken([[0, 0], [0, 0], [0, 0]], moving_objects=0, seed=2)
    _, aligned = deghost_sen2012(s.images, s.exposure, s.inverse_response, **FAST)
    inner = (slice(None), slice(None), slice(None), slice(6, -6), slice(6, -6))
    err_al = (aligned - still.images)[inner].abs().mean((0, 2, 3, 4))
    err_in = (s.images - still.images)[inner].abs().mean((0, 2, 3, 4))
    assert float(err_al[0]) < 0.5 * float(err_in[0]) and float(err_al[2]) < 0.5 * float(err_in[2])


# ----------------------------------------------------------------------------------------------- clip bounds


def test_clip_bounds_respect_the_references_clipping():
    """The radiance agrees with what the reference recorded: at least its saturation level where it is saturated,
    at most its black level where it is black (per channel); without the bounds the synthesis breaks them."""
    s = _shaken([[0, 0], [0, 0], [0, 0]])
    g = s.inverse_response.expand(1, 3, -1)
    t_ref = s.exposure[0, 1]
    levels = torch.tensor([CLIP_EPS, 1.0 - CLIP_EPS]).view(1, 1, 2, 1).expand(1, 3, 2, 1)
    x = apply_response(g, levels)[..., 0] / t_ref  # (1, 3, 2)
    x_blk, x_sat = x[..., 0].view(1, 3, 1, 1), x[..., 1].view(1, 3, 1, 1)
    zr = s.images[:, 1]
    sat, blk = zr >= 1.0 - CLIP_EPS, zr <= CLIP_EPS
    assert bool(sat.any())
    on, _ = deghost_sen2012(s.images, s.exposure, s.inverse_response, **FAST)
    off, _ = deghost_sen2012(s.images, s.exposure, s.inverse_response, clip_bounds=False, **FAST)
    tol = 1e-5
    assert bool((on >= x_sat * (1 - tol))[sat].all()) and bool((on <= x_blk * (1 + tol) + tol)[blk].all())
    assert not bool((off >= x_sat * (1 - tol))[sat].all())


# --------------------------------------------------------------------------------------------------- votes


def test_patch_weights_follow_the_distances():
    cost = torch.tensor([[[[0.0, 1.0, 4.0, math.inf]]]], dtype=torch.float64)
    w = _patch_weights(cost)
    assert w.shape == (1, 1, 4)
    assert float(w[0, 0, 0]) == 1.0 and float(w[0, 0, 3]) == 0.0
    assert float(w[0, 0, 0]) > float(w[0, 0, 1]) > float(w[0, 0, 2]) > 0.0
    # sigma^2 from the 75th percentile of the finite distances: weight exp(-d / (2 q75))
    q = torch.quantile(torch.tensor([0.0, 1.0, 4.0], dtype=torch.float64), 0.75)
    torch.testing.assert_close(w[0, 0, 2], torch.exp(-4.0 / (2 * q)))


def _random_vote_problem(seed=0):
    g = torch.Generator().manual_seed(seed)
    m, n_src, c, h, w, p = 2, 2, 3, 9, 11, 3
    r = p // 2
    src = torch.rand(m, n_src, c, h, w, generator=g, dtype=torch.float64)
    cx = torch.randint(r, w - r, (m, h, w), generator=g)
    cy = torch.randint(r, h - r, (m, h, w), generator=g)
    cs = torch.randint(0, n_src, (m, h, w), generator=g)
    rows = src.permute(0, 1, 3, 4, 2).reshape(-1, c)
    return src, rows, n_src, cx, cy, cs, p


def test_weighted_vote_uniform_weights_equal_plain_vote_and_zero_weight_drops_a_patch():
    src, rows, n_src, cx, cy, cs, p = _random_vote_problem()
    num0, den0 = _vote(rows, n_src, cx, cy, cs, None, None, None, 1.0, 0.0, p)
    pw = torch.full(cx.shape, 0.3, dtype=torch.float64)
    num1, den1 = _vote(rows, n_src, cx, cy, cs, None, None, None, 1.0, 0.0, p, pw)
    torch.testing.assert_close(num1 / den1, num0 / den0, rtol=1e-12, atol=1e-12)
    # one patch with weight 1, all others ~0: its 3 x 3 neighbourhood takes exactly that patch's values
    pw = torch.full(cx.shape, 1e-12, dtype=torch.float64)
    pw[0, 4, 5] = 1.0
    num2, den2 = _vote(rows, n_src, cx, cy, cs, None, None, None, 1.0, 0.0, p, pw)
    got = (num2 / den2)[0, 4, 5]
    want = src[0, cs[0, 4, 5], :, cy[0, 4, 5], cx[0, 4, 5]]
    torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-9)


def test_centre_vote_takes_the_matched_pixel():
    src, rows, n_src, cx, cy, cs, p = _random_vote_problem(1)
    num, den = _vote(rows, n_src, cx, cy, cs, None, None, None, 1.0, 0.0, p, None, True)
    out = (num / den).permute(0, 3, 1, 2)
    bidx = torch.arange(2).view(2, 1, 1)
    want = src[bidx, cs, :, cy, cx].permute(0, 3, 1, 2)
    torch.testing.assert_close(out, want, rtol=0, atol=0)


@pytest.mark.parametrize("vote", ["weighted", "centre"])
def test_votes_keep_the_static_stack(vote):
    """No motion, no shake: every vote reproduces the plain result up to the noise."""
    s = _shaken([[0, 0], [0, 0], [0, 0]], moving_objects=0, seed=4)
    rad, _ = deghost_sen2012(s.images, s.exposure, s.inverse_response, vote=vote, **FAST)
    mean, _ = deghost_sen2012(s.images, s.exposure, s.inverse_response, vote="mean", **FAST)
    assert float(psnr_mu(rad, s.radiance)[0]) > float(psnr_mu(mean, s.radiance)[0]) - 1.0


# ----------------------------------------------------------------------------------------------- arguments


def test_new_arguments_checked_and_stored():
    s = _shaken([[0, 0], [0, 0], [0, 0]])
    z, t, g = s.images, s.exposure, s.inverse_response
    for bad in [{"prealign": -1}, {"prealign": 2.5}, {"clip_bounds": 1}, {"channel_alpha": "no"},
                {"vote": "median"}, {"fine_window": 0}]:
        with pytest.raises(ConfigError):
            deghost_sen2012(z, t, g, **bad)
        with pytest.raises(ConfigError):
            DeghostSen2012(**bad)
    cfg = DeghostSen2012(prealign=None, vote="mean", clip_bounds=False, fine_window=3).get_config()
    assert (cfg["prealign"], cfg["vote"], cfg["clip_bounds"], cfg["fine_window"]) == (None, "mean", False, 3)


def test_authors_setting_reachable_and_fine_window_runs():
    """prealign=None, clip_bounds=False, vote="mean", window on the coarsest scales only: Sen et al.'s method."""
    s = _shaken([[1, 0], [0, 0], [0, -1]], seed=5)
    kw = dict(FAST, iterations_coarse=3, iterations_fine=1)
    rad, aligned = deghost_sen2012(s.images, s.exposure, s.inverse_response, prealign=None, clip_bounds=False,
                                   vote="mean", completeness=0.3, **kw)
    assert bool(torch.isfinite(rad).all()) and torch.equal(aligned[:, 1], s.images[:, 1])
    rad2, _ = deghost_sen2012(s.images, s.exposure, s.inverse_response, fine_window=2, **kw)
    assert bool(torch.isfinite(rad2).all())


def test_translation_matches_align_mtb_convention_and_checks_inputs():
    """The returned shifts realign the frames with apply_shifts (align.mtb's convention); bad input raises."""
    from torchhdr.align import apply_shifts
    from torchhdr.core.errors import ExposureError, ValueRangeError

    s = _shaken([[3, -2], [0, 0], [-4, 1]], height=64, width=80)
    g = s.inverse_response.expand(1, 3, -1)
    est = sen2012_translation(s.images, s.exposure, g)  # reference: the middle frame
    aligned, _ = apply_shifts(s.images, est)
    static = s.masks.all(1)[..., 6:-6, 6:-6].expand(-1, 3, -1, -1)  # (B, 3, h, w): no object, inside the shake
    for k in (0, 2):  # the realigned frames agree with the reference where it is unclipped and static
        ok = static & (s.images[:, 1, :, 6:-6, 6:-6] < 0.98) & (s.images[:, k, :, 6:-6, 6:-6] < 0.98)
        ok &= (s.images[:, 1, :, 6:-6, 6:-6] > 0.02) & (s.images[:, k, :, 6:-6, 6:-6] > 0.02)
        corr_before = torch.corrcoef(torch.stack([s.images[:, k, :, 6:-6, 6:-6][ok], s.images[:, 1, :, 6:-6, 6:-6][ok]]))
        corr_after = torch.corrcoef(torch.stack([aligned[:, k, :, 6:-6, 6:-6][ok], s.images[:, 1, :, 6:-6, 6:-6][ok]]))
        assert float(corr_after[0, 1]) > float(corr_before[0, 1]) + 0.1, (k, corr_before, corr_after)
    bad = s.images.clone()
    bad[0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueRangeError):
        sen2012_translation(bad, s.exposure, g)
    with pytest.raises(ExposureError):
        sen2012_translation(s.images, -s.exposure, g)
    with pytest.raises(ConfigError, match="reference"):
        sen2012_translation(s.images, s.exposure, g, reference=5)
