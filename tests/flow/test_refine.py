"""Weighted non-local median and occlusion-aware weights of flow.gradient_constancy (Sun, Roth & Black 2010)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from torchhdr.core.errors import ConfigError
from torchhdr.flow import (
    FlowGradientConstancy,
    flow_epe,
    flow_gradient_constancy,
    warp_flow,
)
from torchhdr.flow.refine import flow_visibility, weighted_median_flow


def texture(h: int, w: int, seed: int, lo: float, hi: float) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(1, 3, h // 4 + 3, w // 4 + 3, generator=g, dtype=torch.float64)
    x = F.interpolate(x, size=(h + 12, w + 12), mode="bicubic", align_corners=False)[..., 6:-6, 6:-6]
    x = (x - x.amin()) / (x.amax() - x.amin())
    return lo + (hi - lo) * x


def expose(x: torch.Tensor, gain: float) -> torch.Tensor:
    return torch.round((x * gain).clamp(0, 1).pow(1 / 2.2) * 255) / 255


def occlusion_case(h: int = 64, w: int = 80, wb=(1.0, 0.5), wf=(-5.0, 2.0)):
    """A reddish textured square moving by ``wf`` over a textured background moving by ``wb``; the target is one
    stop darker. Returns (source, target, true flow, occluded mask): occluded = background pixels of the target
    hidden by the square in the source."""
    bg, fg = texture(h, w, 0, 0.05, 0.35), texture(h, w, 1, 0.3, 0.6)
    fg[:, 0] += 0.2
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")

    def square(y, x):
        return ((y - 0.5 * h).abs() < 0.22 * h) & ((x - 0.5 * w).abs() < 0.2 * w)

    src = torch.where(square(ys, xs), fg, bg)
    tb = torch.tensor(wb, dtype=torch.float64).reshape(1, 2, 1, 1).expand(1, 2, h, w)
    tf = torch.tensor(wf, dtype=torch.float64).reshape(1, 2, 1, 1).expand(1, 2, h, w)
    in_f = square(ys + wf[1], xs + wf[0])[None, None]
    truth = torch.where(in_f, tf, tb)
    tgt = torch.where(in_f, warp_flow(fg, tf.contiguous())[0], warp_flow(bg, tb.contiguous())[0])
    occluded = (~in_f) & square(ys + wb[1], xs + wb[0])[None, None]
    return expose(src, 1.0), expose(tgt, 0.5), truth, occluded


def test_nl_median_fixes_the_occlusion_boundary(device, dtype):
    """TV flow bleeds the square's motion into the occluded background next to it; the occlusion-aware weighted
    median (the default) takes the flow of the visible background there."""
    src, tgt, truth, occ = occlusion_case()
    src, tgt = src.to(device, dtype), tgt.to(device, dtype)
    m = torch.zeros_like(occ)
    m[..., 4:-4, 4:-4] = True
    off = flow_gradient_constancy(src, tgt, nl_median=0).double().cpu()
    on = flow_gradient_constancy(src, tgt).double().cpu()
    e_off, e_on = float(flow_epe(off, truth, m)), float(flow_epe(on, truth, m))
    o_off, o_on = float(flow_epe(off, truth, m & occ)), float(flow_epe(on, truth, m & occ))
    assert o_off > 1.5  # the case is hard for the plain solver
    assert e_on < 0.5 * e_off, (e_on, e_off)
    assert o_on < 0.3 * o_off, (o_on, o_off)


def test_visibility_weights_help_on_occluded_pixels():
    src, tgt, truth, occ = occlusion_case()
    m = torch.zeros_like(occ)
    m[..., 4:-4, 4:-4] = True
    with_vis = flow_gradient_constancy(src.float(), tgt.float()).double()
    without = flow_gradient_constancy(src.float(), tgt.float(), nl_occlusion=False).double()
    assert float(flow_epe(with_vis, truth, m & occ)) < 0.5 * float(flow_epe(without, truth, m & occ))


def test_weighted_median_restores_an_edge_aligned_with_the_image(device, dtype):
    """A flow step whose TV halo spilled 2 px across the image edge is put back on the edge; a plain median of the
    same window is not."""
    h, w = 16, 24
    guide = texture(h, w, 3, 0.0, 0.05).to(device, dtype)
    guide[..., 12:] += 0.5
    truth = torch.zeros(1, 2, h, w, dtype=dtype, device=device)
    truth[:, 0, :, 12:] = 6.0
    truth[:, 1, :, 12:] = -2.0
    haloed = truth.clone()
    haloed[:, 0, :, 10:12] = 6.0
    haloed[:, 1, :, 10:12] = -2.0
    before = haloed.clone()
    out = weighted_median_flow(haloed, guide, size=5, dilation=2, sigma_space=4.0, sigma_color=0.05)
    assert torch.equal(haloed, before)  # input untouched
    assert out.dtype == dtype and out.shape == truth.shape
    assert float((out - truth).abs().max()) < 1e-6
    plain = F.unfold(F.pad(haloed, (4, 4, 4, 4), mode="replicate"), 5, dilation=2)
    plain = plain.reshape(1, 2, 25, h, w).median(dim=2).values
    assert float((plain - truth).abs().amax()) > 1.0


def test_weighted_median_voters_selection_and_constants():
    g = torch.Generator().manual_seed(0)
    guide = torch.rand(2, 3, 12, 14, generator=g)
    const = torch.full((2, 2, 12, 14), 1.25)
    assert torch.allclose(weighted_median_flow(const, guide), const)
    flow = torch.randn(2, 2, 12, 14, generator=g)
    # invisible pixels do not vote
    vis = torch.zeros(2, 1, 12, 14)
    out = weighted_median_flow(flow, guide, visibility=vis)
    assert torch.equal(out, flow)  # no voter anywhere: unchanged
    sel = torch.zeros(2, 1, 12, 14, dtype=torch.bool)
    sel[1, :, 3:6, 4:9] = True
    part = weighted_median_flow(flow, guide, select=sel)
    full = weighted_median_flow(flow, guide)
    assert torch.equal(part[~sel.expand_as(part)], flow[~sel.expand_as(flow)])
    assert torch.equal(part[sel.expand_as(part)], full[sel.expand_as(full)])
    # batched equals per image
    one = weighted_median_flow(flow[1:], guide[1:])
    assert torch.equal(full[1:], one)


def test_flow_visibility_marks_converging_flow():
    f = torch.zeros(1, 2, 8, 10)
    f[:, 0, :, :5] = 3.0  # left half moves right onto the right half: converging at x = 4, 5
    vis = flow_visibility(f)
    assert float(vis[..., 4:6].max()) < 1e-3 and float(vis[..., :3].min()) == 1.0
    diverging = flow_visibility(-f)
    assert float(diverging.min()) == 1.0  # disocclusion is not occlusion
    res = torch.zeros(1, 1, 8, 10)
    res[..., 0, 0] = 0.3
    assert float(flow_visibility(torch.zeros(1, 2, 8, 10), res)[0, 0, 0, 0]) < 0.05


def test_nl_arguments_are_checked_and_stored():
    img = torch.rand(1, 3, 16, 16)
    with pytest.raises(ConfigError, match="nl_median"):
        flow_gradient_constancy(img, img, nl_median=4)
    with pytest.raises(ConfigError, match="nl_dilation"):
        flow_gradient_constancy(img, img, nl_dilation=0)
    with pytest.raises(ConfigError, match="nl_sigma_color"):
        flow_gradient_constancy(img, img, nl_sigma_color=0.0)
    with pytest.raises(ConfigError, match="nl_occlusion"):
        FlowGradientConstancy(nl_occlusion=1)
    with pytest.raises(ConfigError, match="nl_last_warp"):
        FlowGradientConstancy(nl_last_warp="yes")
    cfg = FlowGradientConstancy(nl_median=7, nl_last_warp=False).get_config()
    assert cfg["nl_median"] == 7 and cfg["nl_last_warp"] is False and cfg["nl_occlusion"] is True
