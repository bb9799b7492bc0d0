"""merge_linear: linear-domain specifics (arithmetic mean, unbiasedness), real data, gradients, module form."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchhdr.core.errors import ConfigError
from torchhdr.merge import MergeLinear, merge_debevec, merge_linear

from .conftest import to_torch_stack
from .test_engine import naive_merge, random_stack


def test_linear_domain_is_arithmetic_mean():
    lut = torch.linspace(0, 1, 256, dtype=torch.float64).expand(1, 256)
    images = torch.tensor([0.4, 0.6], dtype=torch.float64).view(1, 2, 1, 1, 1)  # hat weights 0.4 and 0.4
    exposure = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    rad, _ = merge_linear(images, exposure, lut)
    torch.testing.assert_close(rad.view(()), torch.tensor((0.4 + 0.3) / 2, dtype=torch.float64))


def test_symmetric_pair_arithmetic_vs_geometric():
    """z = 0.5 -+ d get equal hat weights: the linear merge returns their mean 0.5, Debevec's the geometric mean."""
    lut = torch.linspace(0, 1, 256, dtype=torch.float64).expand(1, 256)
    d = torch.tensor([0.05, 0.2, 0.4], dtype=torch.float64)
    images = torch.stack([0.5 - d, 0.5 + d]).view(1, 2, 1, 1, 3)
    exposure = torch.ones(1, 2, dtype=torch.float64)
    lin, _ = merge_linear(images, exposure, lut)
    geo, _ = merge_debevec(images, exposure, lut)
    torch.testing.assert_close(lin.view(3), torch.full((3,), 0.5, dtype=torch.float64))
    torch.testing.assert_close(geo.view(3), (0.25 - d * d).sqrt())


def test_memorial_linear_close_to_debevec(memorial):
    """Real stack (every third frame): merge_linear equals eq. 3.14 computed directly, and with the same weights the
    arithmetic mean is never below Debevec's geometric mean (AM >= GM, pixelwise).

    The two differ a lot on this stack (measured median ratio 1.59): the frames' estimates g(Z)/t disagree by up to
    10x in the dark frames, whose pixels sit on the sensor's noise floor (levels 13-20).
    """
    frames, times, response = memorial
    images = to_torch_stack(frames)[:, ::3].contiguous()
    t = torch.from_numpy(times[::3].copy())[None]
    lut = torch.from_numpy(np.ascontiguousarray(response[:, ::-1].T))
    lin, vl = merge_linear(images, t, lut)
    log, vg = merge_debevec(images, t, lut)
    assert torch.equal(vl, vg)
    ref = naive_merge(images.double(), t.double(), lut.double(), log_domain=False)
    ok = vl.expand_as(lin)
    torch.testing.assert_close(lin[ok].double(), ref[ok], rtol=1e-5, atol=0)
    ratio = (lin / log)[ok]
    assert float(ratio.min()) >= 1 - 1e-5  # AM >= GM
    assert float(ratio.median()) > 1.05  # and the stack is inconsistent enough for the difference to show


def test_gradcheck_images_and_response():
    images = torch.tensor([0.13, 0.27, 0.36, 0.44, 0.58, 0.66, 0.73, 0.87, 0.31, 0.62, 0.09, 0.93],
                          dtype=torch.float64).view(1, 2, 3, 2, 1).requires_grad_(True)
    lut = (torch.linspace(0.05, 1, 6, dtype=torch.float64) ** 2).expand(3, 6).clone().requires_grad_(True)
    exposure = torch.tensor([[0.5, 2.0]], dtype=torch.float64)
    for mode in ("channel", "mean"):
        def fn(z, g, mode=mode):
            return merge_linear(z, exposure, g, weight_mode=mode)[0]

        assert torch.autograd.gradcheck(fn, (images, lut), eps=1e-6, atol=1e-8)


def test_module_equals_function_and_config(device):
    images, exposure, lut = random_stack(device=device)
    op = MergeLinear()
    assert op.op_name == "merge.linear" and op.get_config() == {"weights": "hat", "weight_mode": "channel",
                                                                "clip_mode": "channel", "noise": None, "iterations": 3}
    out_m = op(images, exposure, lut)
    out_f = merge_linear(images, exposure, lut)
    torch.testing.assert_close(out_m[0], out_f[0], rtol=0, atol=0)
    assert torch.equal(out_m[1], out_f[1])
    with pytest.raises(ConfigError, match="weights: expected one of"):
        MergeLinear(weights=None)


def test_registered_with_sample_keys():
    from torchhdr.pipeline import get_op

    spec = get_op("merge.linear")
    assert spec.inputs == ("images", "exposure", "response") and spec.optional_inputs == ("mask",)
    assert spec.outputs == ("radiance", "mask") and spec.differentiable and spec.function is merge_linear
