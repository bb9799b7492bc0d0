"""merge.flow: Kang-style flow-compensated, consistency-weighted merge."""

from __future__ import annotations

import pytest
import torch

from torchhdr.core.errors import ConfigError, ShapeError, ValueRangeError
from torchhdr.flow import flow_to_reference
from torchhdr.merge import MergeFlow, consistency_weight, merge_debevec, merge_flow, merge_linear
from torchhdr.metrics import psnr_mu
from torchhdr.testing import shift_frames, synthetic_stack


def _linear_lut(device=None, dtype=torch.float32):
    return torch.linspace(0, 1, 256, device=device, dtype=dtype).expand(1, 256)


def test_consistency_weight_is_kangs_smooth_falloff():
    d = torch.linspace(0, 2, 201, dtype=torch.float64)
    f = consistency_weight(d, 1.0)
    r = d.clamp(max=1)
    assert torch.allclose(f, torch.where(d < 1, 2 * r**3 - 3 * r**2 + 1, torch.zeros_like(d)))
    assert bool((f[1:] <= f[:-1]).all()) and float(f[0]) == 1.0 and float(f[100:].abs().max()) == 0.0


def test_static_stack_equals_plain_linear_merge(device, dtype):
    """No motion, no noise: every frame is consistent (f_M = 1 up to 8-bit rounding), so the merge is the hat-weighted
    linear average wherever the reference is unclipped."""
    s = synthetic_stack(height=32, width=48, device=device, dtype=dtype, generator=3)
    rad, valid = merge_flow(s.images, s.exposure, s.inverse_response, sigma_max=0.2)
    plain, _ = merge_linear(s.images, s.exposure, s.inverse_response)
    ref_ok = ((s.images[:, 1] > 0) & (s.images[:, 1] < 1)).all(1, keepdim=True).expand_as(rad)
    assert bool(valid.all())
    rel = ((rad - plain).abs() / plain.clamp_min(1e-6))[ref_ok]
    assert float(rel.max()) < 1e-4


def test_zero_flow_equals_no_flow_and_reference_slot_ignores_its_flow(device):
    s = synthetic_stack(height=20, width=24, moving_objects=1, device=device, generator=1)
    a, va = merge_flow(s.images, s.exposure, s.inverse_response)
    flow = torch.zeros(1, 3, 2, 20, 24, device=device)
    flow[:, 1] = 3.0  # the reference is never warped
    b, vb = merge_flow(s.images, s.exposure, s.inverse_response, flow)
    assert torch.equal(a, b) and torch.equal(va, vb)


def test_known_translation_with_the_true_flow_recovers_the_static_merge():
    """Frames shifted by known integers, merged with the exact constant backward flow: the same radiance as the
    unshifted stack on pixels whose sources are inside the frames."""
    base = synthetic_stack(height=40, width=56, generator=5, dtype=torch.float64)
    shifts = torch.tensor([[[3, -2], [0, 0], [-4, 1]]])
    moved = synthetic_stack(height=40, width=56, generator=5, dtype=torch.float64, shifts=shifts)
    flow = torch.zeros(1, 3, 2, 40, 56, dtype=torch.float64)
    flow[0, :, 0] = -shifts[0, :, 0, None, None].double()
    flow[0, :, 1] = -shifts[0, :, 1, None, None].double()
    want, _ = merge_flow(base.images, base.exposure, base.inverse_response)
    got, _ = merge_flow(moved.images, moved.exposure, moved.inverse_response, flow)
    without, _ = merge_flow(moved.images, moved.exposure, moved.inverse_response)
    inner = (slice(None), slice(None), slice(4, -4), slice(5, -5))
    assert torch.allclose(got[inner], want[inner], rtol=1e-9, atol=1e-12)
    assert float((without[inner] - want[inner]).abs().max()) > 1e-2  # the shifts matter


def test_ghost_is_rejected_inside_the_motion_mask():
    """Moving objects, no flow: the consistency weights keep the reference's content where objects moved (PSNR-mu
    inside the motion mask far above the plain merge), and the flow version is at least as good."""
    s = synthetic_stack(height=64, width=96, moving_objects=3, object_scale=1.5, noise=(0.01, 0.002), generator=2,
                        dtype=torch.float64)
    moving = (~s.masks.all(1)).expand(1, 3, 64, 96)
    plain, _ = merge_debevec(s.images, s.exposure, s.inverse_response)
    rejected, _ = merge_flow(s.images, s.exposure, s.inverse_response)
    flow = flow_to_reference(s.images, warps=2, sor_iterations=4)
    flowed, _ = merge_flow(s.images, s.exposure, s.inverse_response, flow)
    p_plain = float(psnr_mu(plain, s.radiance, mask=moving)[0])
    p_rej = float(psnr_mu(rejected, s.radiance, mask=moving)[0])
    p_flow = float(psnr_mu(flowed, s.radiance, mask=moving)[0])
    assert p_rej > p_plain + 5.0, (p_plain, p_rej)
    assert p_flow > p_plain + 5.0, (p_plain, p_flow)


def test_saturated_reference_takes_the_consistent_frame_and_rejects_a_dark_intruder():
    """Reference saturated everywhere; the short frame sees radiance 0.6 (consistent: it would saturate the
    reference) except where a dark object (0.05) moved in. Consistent pixels take the short frame's radiance; at the
    intruder nothing is consistent, so the reference's own bound is kept and flagged invalid (no ghost, no hole)."""
    g = _linear_lut()
    t = torch.tensor([[1.0, 4.0]])
    z = torch.empty(1, 2, 1, 4, 4)
    z[0, 0] = 0.6
    z[0, 0, 0, 1, 1] = 0.05
    z[0, 1] = 1.0
    rad, valid = merge_flow(z, t, g, reference=1)
    assert torch.allclose(rad[0, 0, 0, 0], torch.tensor(0.6))
    assert torch.allclose(rad[0, 0, 1, 1], torch.tensor(0.25))  # g(1) / t_ref: the lower bound
    assert not bool(valid[0, 0, 1, 1]) and int(valid.sum()) == 15
    plain, _ = merge_debevec(z, t, g)
    assert torch.allclose(plain[0, 0, 1, 1], torch.tensor(0.05))  # the plain merge shows the ghost


def test_best_fill_picks_one_frame_blend_averages():
    """Two consistent frames that disagree (0.5 and 0.7 after re-exposure) where the reference is saturated."""
    g = _linear_lut(dtype=torch.float64)
    t = torch.tensor([[1.0, 1.0, 4.0]], dtype=torch.float64)
    z = torch.empty(1, 3, 1, 2, 2, dtype=torch.float64)
    z[0, 0], z[0, 1], z[0, 2] = 0.5, 0.7, 1.0
    best, _ = merge_flow(z, t, g, reference=2, fill="best")
    blend, _ = merge_flow(z, t, g, reference=2, fill="blend")
    assert torch.allclose(best, torch.full_like(best, 0.5))  # hat weight of 0.5 beats 0.7
    w0, w1 = 0.5, 0.3
    assert torch.allclose(blend, torch.full_like(blend, (w0 * 0.5 + w1 * 0.7) / (w0 + w1)))


def test_mask_removes_pixels_and_is_warped_with_the_frame():
    g = _linear_lut(dtype=torch.float64)
    t = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    z = torch.empty(1, 2, 1, 3, 5, dtype=torch.float64)
    z[0, 0], z[0, 1] = 0.2, 0.4
    z[0, 0, 0, :, 3] = 0.22  # consistent within sigma_max but off: visible when frame 0 is used
    mask = torch.ones(1, 2, 1, 3, 5, dtype=torch.bool)
    mask[0, 0, 0, :, 3] = False
    flow = torch.zeros(1, 2, 2, 3, 5, dtype=torch.float64)
    flow[0, 0, 0] = 1.0  # out(x) = frame0(x + 1): the masked column 3 lands on column 2
    rad, _ = merge_flow(z, t, g, flow, mask, reference=1)
    assert torch.allclose(rad[0, 0, :, 2], torch.full((3,), 0.2, dtype=torch.float64))  # frame 0 masked there: reference only
    unmasked, _ = merge_flow(z, t, g, flow, reference=1)
    assert float((unmasked[0, 0, :, 2] - 0.2).abs().min()) > 1e-3


def test_batched_equals_per_stack_and_module_equals_function():
    s = synthetic_stack(batch=2, height=24, width=32, moving_objects=2, generator=4)
    flow = torch.randn(2, 3, 2, 24, 32, generator=torch.Generator().manual_seed(0))
    rad, valid = merge_flow(s.images, s.exposure, s.inverse_response, flow, weights="mitsunaga_nayar")
    for b in range(2):
        one, v1 = merge_flow(s.images[b:b + 1], s.exposure[b:b + 1], s.inverse_response[b:b + 1], flow[b:b + 1],
                             weights="mitsunaga_nayar")
        assert torch.allclose(rad[b:b + 1], one, rtol=1e-6) and torch.equal(valid[b:b + 1], v1)
    op = MergeFlow(weights="mitsunaga_nayar")
    out, v = op(s.images, s.exposure, s.inverse_response, flow)
    assert torch.equal(out, rad) and torch.equal(v, valid)
    assert op.get_config() == {"reference": None, "weights": "mitsunaga_nayar", "sigma_max": 16 / 255,
                               "fill": "best", "estimator": "linear"}


def test_log_estimator_and_inputs_untouched_and_gradients_finite():
    s = synthetic_stack(height=16, width=20, moving_objects=1, generator=6, dtype=torch.float64)
    images = s.images.clone().requires_grad_(True)
    flow = torch.zeros(1, 3, 2, 16, 20, dtype=torch.float64)
    before = images.detach().clone()
    rad, _ = merge_flow(images, s.exposure, s.inverse_response, flow, estimator="log")
    rad.sum().backward()
    assert torch.equal(images.detach(), before)
    assert torch.isfinite(images.grad).all() and float(images.grad.abs().sum()) > 0
    lin, _ = merge_flow(s.images, s.exposure, s.inverse_response, flow)
    assert float(((rad.detach() - lin).abs() / lin).median()) < 0.05


def test_clipped_everywhere_and_black_frames_stay_finite():
    g = _linear_lut()
    z = torch.zeros(1, 3, 3, 4, 4)
    z[0, 2] = 1.0
    rad, valid = merge_flow(z, torch.tensor([[1.0, 2.0, 4.0]]), g)
    assert torch.isfinite(rad).all() and float(rad.min()) >= 0 and not bool(valid.any())


@pytest.mark.parametrize(
    "kwargs, err, match",
    [
        ({"sigma_max": 0.0}, ConfigError, "sigma_max"),
        ({"fill": "mean"}, ConfigError, "fill"),
        ({"estimator": "robertson"}, ConfigError, "estimator"),
        ({"weights": "granados"}, ConfigError, "noise"),
        ({"weights": "nope"}, ConfigError, "weights"),
        ({"reference": 5}, ConfigError, "reference"),
    ],
)
def test_bad_arguments_raise_typed_errors(kwargs, err, match):
    s = synthetic_stack(height=8, width=8, generator=0)
    with pytest.raises(err, match=match):
        merge_flow(s.images, s.exposure, s.inverse_response, **kwargs)
    if "reference" not in kwargs:
        with pytest.raises(err, match=match):
            MergeFlow(**kwargs)


def test_bad_flow_and_mask_raise_typed_errors():
    s = synthetic_stack(height=8, width=8, generator=0)
    with pytest.raises(ShapeError, match="flow"):
        merge_flow(s.images, s.exposure, s.inverse_response, torch.zeros(1, 3, 2, 8, 7))
    bad = torch.zeros(1, 3, 2, 8, 8)
    bad[0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueRangeError, match="flow"):
        merge_flow(s.images, s.exposure, s.inverse_response, bad)
    with pytest.raises(ShapeError, match="mask"):
        merge_flow(s.images, s.exposure, s.inverse_response, None, torch.ones(1, 2, 1, 8, 8, dtype=torch.bool))
    moved, _ = shift_frames(s.images, torch.tensor([[[1, 0], [0, 0], [0, 1]]]))
    rad, _ = merge_flow(moved, s.exposure, s.inverse_response)
    assert torch.isfinite(rad).all()
