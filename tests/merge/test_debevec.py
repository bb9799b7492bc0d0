"""merge_debevec: OpenCV parity on real data, log-domain specifics, gradients, module form."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchhdr.core.errors import ConfigError
from torchhdr.merge import MergeDebevec, merge_debevec

from .conftest import to_torch_stack
from .test_engine import naive_merge, random_stack


def _unclipped(frames_bgr) -> np.ndarray:
    """(H, W) bool: every channel has at least one frame with 0 < Z < 255."""
    u8 = np.stack(frames_bgr)
    return ((u8 > 0) & (u8 < 255)).any(axis=0).all(axis=-1)


@pytest.mark.parametrize("subset", ["all16", "long3"])
def test_matches_cv2_merge_debevec_on_memorial(memorial, subset):
    """Given OpenCV's response, merge.debevec(weights=opencv, weight_mode=mean) reproduces cv2.MergeDebevec.

    Compared pixels ("OpenCV does not saturate"): OpenCV's output is finite and every channel has at least one frame
    with 0 < Z < 255 -- exactly where our ``valid`` is True (asserted). ``long3`` keeps the three longest exposures
    (32, 16, 8 s) so that the bright windows are clipped in every frame: there OpenCV returns its epsilon-weighted
    average of clipped values while we return g(255)/t of the shortest frame and flag the pixel.
    Measured: max relative error 3.3e-6 (all16: all 393,216 pixels compared) and 2.0e-6 (long3: 358,760 pixels
    compared, 34,456 clipped in some channel in all three frames).
    """
    cv2 = pytest.importorskip("cv2")
    frames, times, response = memorial
    if subset == "long3":
        frames, times = frames[:3], times[:3]
    ref_bgr = cv2.createMergeDebevec().process(frames, times, response.reshape(256, 1, 3).copy())
    ref = torch.from_numpy(np.ascontiguousarray(ref_bgr[..., ::-1])).permute(2, 0, 1).unsqueeze(0)

    images = to_torch_stack(frames)
    lut = torch.from_numpy(np.ascontiguousarray(response[:, ::-1].T))  # (3, 256) in RGB order
    rad, valid = merge_debevec(images, torch.from_numpy(times)[None], lut, weights="opencv", weight_mode="mean")

    unclipped = torch.from_numpy(_unclipped(frames))
    compare = unclipped & torch.from_numpy(np.isfinite(ref_bgr).all(axis=-1))
    assert torch.equal(valid[0, 0], unclipped)
    rel = ((rad - ref).abs() / ref.abs())[0].permute(1, 2, 0)[compare]
    assert float(rel.max()) <= 1e-3, float(rel.max())
    if subset == "all16":
        assert bool(compare.all())
    else:
        clipped = ~unclipped
        assert int(clipped.sum()) > 100  # the windows
        # fallback, per clipped channel: g(Z)/t of the shortest frame if Z_short >= 0.5, else of the longest frame
        def g_over_t(k):
            z = images[0, k]
            return torch.gather(lut, 1, (z * 255).round().long().view(3, -1)).view_as(z) / float(times[k])

        k_short, k_long = int(np.argmin(times)), int(np.argmax(times))
        expected = torch.where(images[0, k_short] >= 0.5, g_over_t(k_short), g_over_t(k_long))
        u8 = np.stack(frames)[..., ::-1]
        ch_clipped = torch.from_numpy(np.ascontiguousarray(~((u8 > 0) & (u8 < 255)).any(axis=0))).permute(2, 0, 1)
        sat = ch_clipped & (images[0, k_short] >= 0.5)
        assert int(sat.sum()) > 100 and int((ch_clipped & ~sat).sum()) > 0  # both sides occur (windows, black border)
        torch.testing.assert_close(rad[0][ch_clipped], expected[ch_clipped])
        assert bool(torch.isfinite(rad).all())


def test_memorial_hat_channel_close_to_opencv_mode(memorial):
    """The default (hat, per channel) differs from the OpenCV mode only by the weighting: same scale, close values.

    Measured on all 16 frames: median |log ratio| 0.027 (99th percentile 0.23).
    """
    frames, times, response = memorial
    images = to_torch_stack(frames)
    lut = torch.from_numpy(np.ascontiguousarray(response[:, ::-1].T))
    t = torch.from_numpy(times)[None]
    a, va = merge_debevec(images, t, lut)
    b, vb = merge_debevec(images, t, lut, weights="opencv", weight_mode="mean")
    assert bool(va.all()) and bool(vb.all())
    log_diff = (a.log() - b.log()).abs()
    assert float(log_diff.median()) < 0.05 and bool(torch.isfinite(a).all())


def test_log_domain_is_geometric_mean():
    """Two frames with equal weights: E is the geometric mean of their g(Z)/t."""
    lut = torch.linspace(0, 1, 256, dtype=torch.float64).expand(1, 256)
    images = torch.tensor([0.4, 0.6], dtype=torch.float64).view(1, 2, 1, 1, 1)  # hat weights 0.4 and 0.4
    exposure = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    rad, _ = merge_debevec(images, exposure, lut)
    torch.testing.assert_close(rad.view(()), torch.tensor(0.4 * 0.3, dtype=torch.float64).sqrt())


def test_gradcheck_images_and_response():
    gen = torch.Generator().manual_seed(7)
    # values away from the LUT knots (multiples of 0.2) and from the hat's kink at 0.5
    images = torch.tensor([0.13, 0.27, 0.36, 0.44, 0.58, 0.66, 0.73, 0.87], dtype=torch.float64)
    images = images[torch.randperm(8, generator=gen)].repeat(3)[: 2 * 3 * 2 * 2].view(1, 2, 3, 2, 2)
    images.requires_grad_(True)
    lut = (torch.linspace(0.05, 1, 6, dtype=torch.float64) ** 2).expand(3, 6).clone().requires_grad_(True)
    exposure = torch.tensor([[0.5, 2.0]], dtype=torch.float64)
    for mode in ("channel", "mean"):
        def fn(z, g, mode=mode):
            return merge_debevec(z, exposure, g, weight_mode=mode)[0]

        assert torch.autograd.gradcheck(fn, (images, lut), eps=1e-6, atol=1e-8)


def test_gradient_finite_at_fallback_and_black():
    images, exposure, lut = random_stack(b=1, n=3, h=2, w=2)
    images[0, :, :, 0, 0] = 1.0
    images[0, :, :, 1, 1] = 0.0
    images.requires_grad_(True)
    lut = lut.clone().requires_grad_(True)
    rad, _ = merge_debevec(images, exposure, lut)
    rad.sum().backward()
    assert bool(torch.isfinite(images.grad).all()) and bool(torch.isfinite(lut.grad).all())
    assert float(lut.grad[:, -1].abs().sum()) > 0  # the saturated fallback depends on g(1)


def test_module_equals_function_and_config(device):
    images, exposure, lut = random_stack(device=device)
    mask = torch.ones(2, 3, 1, 5, 7, dtype=torch.bool, device=device)
    mask[:, 0, :, 0] = False
    op = MergeDebevec(weights="opencv", weight_mode="mean")
    assert op.op_name == "merge.debevec" and op.get_config() == {"weights": "opencv", "weight_mode": "mean",
                                                                 "clip_mode": "channel", "noise": None,
                                                                 "iterations": 3}
    assert "weights='opencv'" in op.extra_repr()
    for m in (None, mask):
        out_m = op(images, exposure, lut, m)
        out_f = merge_debevec(images, exposure, lut, m, weights="opencv", weight_mode="mean")
        torch.testing.assert_close(out_m[0], out_f[0], rtol=0, atol=0)
        assert torch.equal(out_m[1], out_f[1])
    with pytest.raises(ConfigError, match="weights: expected one of 'hat', 'opencv', .*got 'box'"):
        MergeDebevec(weights="box")
    with pytest.raises(ConfigError, match="weight_mode: expected one of"):
        MergeDebevec(weight_mode=3)


def test_registered_with_sample_keys():
    from torchhdr.pipeline import get_op

    spec = get_op("merge.debevec")
    assert spec.inputs == ("images", "exposure", "response") and spec.optional_inputs == ("mask",)
    assert spec.outputs == ("radiance", "mask") and spec.differentiable and spec.function is merge_debevec


def test_naive_reference_agrees_for_mean_mode_opencv():
    """Sanity of the shared reference itself on data OpenCV-style weights never see clipped."""
    images, exposure, lut = random_stack(b=1, n=2, h=2, w=2)
    a = naive_merge(images, exposure, lut, weights="opencv", weight_mode="mean")
    b, _ = merge_debevec(images, exposure, lut, weights="opencv", weight_mode="mean")
    torch.testing.assert_close(a, b)
