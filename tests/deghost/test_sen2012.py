"""deghost.sen2012: patch-based HDR reconstruction of dynamic scenes (Sen et al. 2012)."""

from __future__ import annotations

import inspect
import itertools

import pytest
import torch

from torchhdr.calibration.response import apply_response
from torchhdr.core.errors import (
    ConfigError,
    DTypeError,
    ExposureError,
    ShapeError,
    ValueRangeError,
)
from torchhdr.deghost import (
    DeghostSen2012,
    alpha_trapezoid,
    deghost_sen2012,
    sen2012_iterations,
    sen2012_merge,
    sen2012_scales,
    sen2012_sources,
)
from torchhdr.deghost.sen2012 import _vote
from torchhdr.merge import merge_debevec
from torchhdr.metrics import psnr_mu
from torchhdr.patchmatch import coherence_sums, completeness_sums
from torchhdr.pipeline.registry import get_op
from torchhdr.testing import synthetic_stack

#: small, fast settings (48 x 64: three scales 16 -> 48 px)
FAST = {"patch_size": 5, "scales": 3, "min_size": 16, "iterations_coarse": 6, "iterations_fine": 2, "window": 4,
        "window_scales": 1}


def _dynamic(seed: int = 3, device="cpu", dtype=torch.float32):
    """The evaluation protocol at 48 x 64: large objects, reference saturated on a quarter of the pixels."""
    return synthetic_stack(batch=1, frames=3, height=48, width=64, stops=2.0, moving_objects=3, object_scale=1.5,
                           scale=8.0, noise=(0.01, 0.002), bits=8, generator=seed, dtype=dtype, device=device)


def _truth_frames(s):
    """Noise-free frames of the reference view at every exposure: ``f(clip(scale t_n R_ref))``."""
    x = s.scale.view(-1, 1, 1, 1, 1) * s.exposure[:, :, None, None, None] * s.radiance[:, None]
    return s.forward_response.forward(x.clamp(0, 1).to(torch.float64)).to(s.images.dtype)


@pytest.fixture(scope="module")
def dynamic():
    s = _dynamic()
    rad, aligned = deghost_sen2012(s.images, s.exposure, s.inverse_response, **FAST)
    return s, rad, aligned


# ------------------------------------------------------------------------------------------------- sub-steps


def test_alpha_trapezoid_shape_and_values():
    z = torch.tensor([0.0, 0.1, 0.2, 0.5, 0.9, 0.95, 1.0], dtype=torch.float64)
    a = alpha_trapezoid(z, low=0.2, high=0.9)
    torch.testing.assert_close(a, torch.tensor([0.0, 0.5, 1.0, 1.0, 1.0, 0.5, 0.0], dtype=torch.float64))
    with pytest.raises(ConfigError, match="alpha_low"):
        alpha_trapezoid(z, low=0.6, high=0.5)
    with pytest.raises(ConfigError, match="alpha_low"):
        alpha_trapezoid(z, low=0.0, high=0.5)


def test_scales_and_iterations():
    sizes = sen2012_scales(1024, 768, scales=10, min_size=35)
    assert len(sizes) == 10 and sizes[-1] == (1024, 768) and min(sizes[0]) == 35
    assert all(a[0] < b[0] and a[1] < b[1] for a, b in itertools.pairwise(sizes))
    assert sen2012_scales(30, 40, scales=10, min_size=35) == [(30, 40)]
    assert sen2012_iterations(10, coarse=50, fine=5) == [50, 45, 40, 35, 30, 25, 20, 15, 10, 5]
    geo = sen2012_iterations(5, coarse=16, fine=1, schedule="geometric")
    assert geo == [16, 8, 4, 2, 1]
    with pytest.raises(ConfigError, match="schedule"):
        sen2012_iterations(3, schedule="cubic")


def test_sources_reexpose_and_mask_uninformative_pixels():
    s = synthetic_stack(height=16, width=24, generator=1, noise=None, bits=None)
    src, mask = sen2012_sources(s.images, s.exposure, s.inverse_response.expand(1, 3, -1), targets=[0, 2])
    assert src.shape == (1, 2, 3, 3, 16, 24) and mask.shape == (1, 2, 3, 1, 16, 24)
    torch.testing.assert_close(src[:, 0, 0], s.images[:, 0], rtol=0, atol=0)  # own frame unchanged
    torch.testing.assert_close(src[:, 1, 2], s.images[:, 2], rtol=0, atol=0)
    # darkening the saturated pixels of the long frame is not informative; brightening them is kept (stays 1)
    sat_long = (s.images[:, 2] >= 1.0).any(1, keepdim=True)
    assert bool(sat_long.any())
    assert not bool(mask[:, 0, 2][sat_long].any())
    assert bool(mask[:, 1, 1].all())  # reference brightened to the long exposure: never black in this scene
    # where the source is informative the re-exposure reproduces the target frame (no noise, no quantisation)
    ok = mask[:, 0, 1] & (s.images[:, 0] > 0.02).all(1, keepdim=True) & (s.images[:, 1] < 0.98).all(1, keepdim=True)
    err = (src[:, 0, 1] - s.images[:, 0]).abs()[ok.expand(-1, 3, -1, -1)]
    assert float(err.max()) < 2e-3


def test_merge_injects_reference():
    s = synthetic_stack(height=12, width=16, generator=2)
    g = s.inverse_response
    x_ref = apply_response(g, s.images[:, 1]) / s.exposure[:, 1].view(1, 1, 1, 1)
    one = torch.ones(1, 1, 12, 16)
    torch.testing.assert_close(sen2012_merge(s.images, s.exposure, g, x_ref, one), x_ref)
    plain, _ = merge_debevec(s.images, s.exposure, g)
    merged = sen2012_merge(s.images, s.exposure, g, x_ref, torch.zeros_like(one))
    assert float(psnr_mu(merged, s.radiance)[0]) > float(psnr_mu(plain, s.radiance)[0]) - 1.0


def test_vote_equals_library_bds_vote():
    g = torch.Generator().manual_seed(0)
    m, n_src, c, h, w, p = 2, 3, 3, 11, 13, 5
    r = p // 2
    src = torch.rand(m, n_src, c, h, w, generator=g, dtype=torch.float64)
    own = torch.rand(m, c, h, w, generator=g, dtype=torch.float64)
    # random NNFs whose source patches lie inside (as patchmatch_search returns them)
    cx = torch.randint(r, w - r, (m, h, w), generator=g)
    cy = torch.randint(r, h - r, (m, h, w), generator=g)
    cs = torch.randint(0, n_src, (m, h, w), generator=g)
    tx = torch.randint(r, w - r, (m, h, w), generator=g)
    ty = torch.randint(r, h - r, (m, h, w), generator=g)
    px, py = torch.arange(w).view(1, 1, w), torch.arange(h).view(1, h, 1)
    rows = src.permute(0, 1, 3, 4, 2).reshape(-1, c)
    num, den = _vote(rows, n_src, cx, cy, cs, own.permute(0, 2, 3, 1).contiguous(), tx, ty, 0.7, 0.3, p)
    ours = (num / den).permute(0, 3, 1, 2)
    # library sums: coherence over the stack, completeness from `own` (its only source) through the reverse field;
    # both terms have h w patches, so vote_bds's 1 / N normalisations cancel
    off = torch.stack([cx - px, cy - py], 1)
    rev = torch.stack([tx - px, ty - py], 1)
    nc, dc = coherence_sums(src, off, cs.unsqueeze(1), patch_size=p)
    nm, dm = completeness_sums(own, rev, size=(h, w), patch_size=p)
    lib = (0.7 * nc + 0.3 * nm) / (0.7 * dc + 0.3 * dm)
    torch.testing.assert_close(ours, lib, rtol=1e-12, atol=1e-12)
    # completeness 0: plain coherence voting
    num, den = _vote(rows, n_src, cx, cy, cs, None, None, None, 1.0, 0.0, p)
    torch.testing.assert_close((num / den).permute(0, 3, 1, 2), nc / dc, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------- the method


def test_shapes_dtype_device_and_reference_slot(device, dtype):
    s = _dynamic(device=device, dtype=dtype)
    rad, aligned = deghost_sen2012(s.images, s.exposure, s.inverse_response, **FAST)
    assert rad.shape == (1, 3, 48, 64) and aligned.shape == s.images.shape
    assert rad.dtype == dtype and aligned.dtype == dtype and rad.device == s.images.device
    assert bool(torch.isfinite(rad).all()) and bool((rad >= 0).all())
    assert bool((aligned >= 0).all()) and bool((aligned <= 1).all())
    assert torch.equal(aligned[:, 1], s.images[:, 1])


def test_deterministic_under_fixed_seed():
    s = _dynamic(seed=5)
    kw = dict(FAST, iterations_coarse=3, iterations_fine=1)
    a = deghost_sen2012(s.images, s.exposure, s.inverse_response, seed=7, **kw)
    b = deghost_sen2012(s.images, s.exposure, s.inverse_response, seed=7, **kw)
    c = deghost_sen2012(s.images, s.exposure, s.inverse_response, seed=8, **kw)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[1], c[1])  # the seed drives the random search


def test_static_stack_equals_plain_merge():
    """No motion: nothing to hallucinate, the result is the plain merge up to the vote's resampling.

    Measured at 48 x 64 (seed 4): PSNR-mu 26.2 dB against the truth (plain merge 24.1 dB: the multi-source votes
    also denoise the short frame's dark parts) and 30.6 dB against the plain merge."""
    s = synthetic_stack(batch=1, frames=3, height=48, width=64, stops=2.0, scale=8.0, noise=(0.01, 0.002), bits=8,
                        generator=4)
    plain, _ = merge_debevec(s.images, s.exposure, s.inverse_response)
    rad, aligned = deghost_sen2012(s.images, s.exposure, s.inverse_response, **FAST)
    p_plain = float(psnr_mu(plain, s.radiance)[0])
    p_sen = float(psnr_mu(rad, s.radiance)[0])
    assert p_sen > p_plain - 1.0, (p_sen, p_plain)
    assert float(psnr_mu(rad, plain)[0]) > 30.0
    # the aligned frames are each frame's noise-free view at its own exposure up to the noise (where the other frames
    # are less noisy they even get closer to it than the input frame)
    truth = _truth_frames(s)
    for k in (0, 2):
        err_al = (aligned[:, k] - truth[:, k]).abs()
        err_in = (s.images[:, k] - truth[:, k]).abs()
        assert float(err_al.median()) < float(err_in.median()) + 1.0 / 255, k
        assert float(err_al.mean()) < 2.0 * float(err_in.mean()) + 2.0 / 255, k


def test_dynamic_stack_removes_the_ghost(dynamic):
    s, rad, _aligned = dynamic
    moving = (~s.masks.all(1)).expand(-1, 3, -1, -1)
    plain, _ = merge_debevec(s.images, s.exposure, s.inverse_response)
    p_plain = float(psnr_mu(plain, s.radiance, mask=moving)[0])
    p_sen = float(psnr_mu(rad, s.radiance, mask=moving)[0])
    assert p_sen > p_plain + 5.0, (p_sen, p_plain)  # the ghost of the plain merge is gone
    assert float(psnr_mu(rad, s.radiance)[0]) > float(psnr_mu(plain, s.radiance)[0]) + 2.0


def test_aligned_frames_keep_their_own_exposure(dynamic):
    """Each aligned frame is the reference view as frame k's exposure records it (noise-free truth
    ``f(scale t_k R_ref)``): inside the motion masks far closer to it than the input frame, which shows the objects
    elsewhere; saturated where that exposure saturates."""
    s, _rad, aligned = dynamic
    truth = _truth_frames(s)
    moving = (~s.masks.all(1)).expand(-1, 3, -1, -1)
    for k in (0, 2):
        err_al = (aligned[:, k] - truth[:, k]).abs()
        err_in = (s.images[:, k] - truth[:, k]).abs()
        assert float(err_al[moving].mean()) < 0.5 * float(err_in[moving].mean()), k
        assert float(err_al.median()) < float(err_in.median()) + 1.0 / 255, k
    sat = truth[:, 2] >= 1.0
    assert bool(sat.any()) and float(aligned[:, 2][sat].mean()) > 0.97


def test_single_frame_and_empty_batch():
    s = synthetic_stack(frames=1, height=12, width=16, generator=0)
    rad, aligned = deghost_sen2012(s.images, s.exposure, s.inverse_response, patch_size=3)
    x_ref = apply_response(s.inverse_response, s.images[:, 0]) / s.exposure[:, 0].view(1, 1, 1, 1)
    torch.testing.assert_close(rad, x_ref)
    assert torch.equal(aligned, s.images)
    rad0, al0 = deghost_sen2012(torch.zeros(0, 2, 3, 12, 16), torch.ones(0, 2), s.inverse_response[0], patch_size=3)
    assert rad0.shape == (0, 3, 12, 16) and al0.shape == (0, 2, 3, 12, 16)


def test_module_equals_function_and_input_untouched():
    s = _dynamic(seed=6)
    images = s.images.clone()
    kw = dict(FAST, iterations_coarse=2, iterations_fine=1)
    op = DeghostSen2012(**kw)
    rad_m, al_m = op(s.images, s.exposure, s.inverse_response)
    rad_f, al_f = deghost_sen2012(s.images, s.exposure, s.inverse_response, **kw)
    assert torch.equal(rad_m, rad_f) and torch.equal(al_m, al_f)
    assert torch.equal(s.images, images)
    # module arguments == function keyword-only arguments (same defaults)
    fn = {k: v.default for k, v in inspect.signature(deghost_sen2012).parameters.items() if v.kind == v.KEYWORD_ONLY}
    mod = {k: v.default for k, v in inspect.signature(DeghostSen2012.__init__).parameters.items() if k != "self"}
    assert fn == mod
    assert DeghostSen2012().get_config() == fn
    spec = get_op("deghost.sen2012")
    assert spec.inputs == ("images", "exposure", "response") and spec.outputs == ("radiance", "images")
    assert not spec.differentiable


def test_bad_inputs():
    s = synthetic_stack(height=12, width=16, generator=0)
    z, t, g = s.images, s.exposure, s.inverse_response
    with pytest.raises(ShapeError, match="B, N, C, H, W"):
        deghost_sen2012(z[:, 0], t, g)
    with pytest.raises(DTypeError):
        deghost_sen2012((z * 255).to(torch.int16), t, g)  # (uint8 codes are taken)
    with pytest.raises(ValueRangeError):
        deghost_sen2012(z * 2.0, t, g)
    with pytest.raises(ExposureError, match="exposure"):
        deghost_sen2012(z, t[:, :2], g)
    with pytest.raises(ExposureError, match="> 0"):
        deghost_sen2012(z, -t, g)
    with pytest.raises(ShapeError, match="response"):
        deghost_sen2012(z, t, g[..., :1])
    with pytest.raises(ShapeError, match="patch_size"):
        deghost_sen2012(z[..., :5, :5], t, g)
    with pytest.raises(ConfigError, match="reference"):
        deghost_sen2012(z, t, g, reference=3)
    for bad in [{"patch_size": 4}, {"scales": 0}, {"coherence": 0.0}, {"completeness": -1.0},
                {"schedule": "fast"}, {"window": 0}, {"alpha_low": 0.9, "alpha_high": 0.5}, {"projection": 0},
                {"multi_source": 1}, {"init": "zeros"}, {"seed": -1}, {"seed": 1.5}]:
        with pytest.raises(ConfigError):
            deghost_sen2012(z, t, g, **bad)
        with pytest.raises(ConfigError):
            DeghostSen2012(**bad)
