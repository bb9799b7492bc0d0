"""Census candidate selection and unmatched-pixel fill of flow.gradient_constancy (large displacements, occlusions)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from torchhdr.core.errors import ConfigError
from torchhdr.flow import FlowGradientConstancy, flow_epe, flow_gradient_constancy
from torchhdr.flow.candidates import (
    census_descriptor,
    fill_unmatched,
    match_cost,
    select_flow_candidates,
)


def texture(h: int, w: int, seed: int, lo: float, hi: float, cell: int = 3) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(1, 3, h // cell + 3, w // cell + 3, generator=g, dtype=torch.float64)
    x = F.interpolate(x, size=(h + 12, w + 12), mode="bicubic", align_corners=False)[..., 6:-6, 6:-6]
    x = (x - x.amin()) / (x.amax() - x.amin())
    return lo + (hi - lo) * x


def layered_pair(h: int = 40, w: int = 96, ub: float = -2.0, uf: float = -12.0, x0: int = 40, x1: int = 72,
                 cell: int = 3):
    """Stereo-like layers along x: a dark textured foreground at target columns [x0, x1) with flow ``uf`` over a
    bright textured background with flow ``ub`` (backward flows, ``target(x) = source(x + u)``). The source is
    re-exposed through a non-linear monotone curve. Returns (source, target, true flow, occluded mask): occluded =
    the background strip [x0 + uf - ub, x0) whose match is covered by the foreground in the source."""
    tb, tf = texture(h, w + 40, 0, 0.5, 0.95, cell), texture(h, w + 40, 1, 0.05, 0.4, cell)
    cols = torch.arange(w)
    s_fg = (cols >= x0 + int(uf)) & (cols < x1 + int(uf))  # source columns showing the foreground
    src = torch.where(s_fg, tf[..., 20 + cols], tb[..., 20 + cols])
    t_fg = (cols >= x0) & (cols < x1)
    tgt = torch.where(t_fg, tf[..., 20 + cols + int(uf)], tb[..., 20 + cols + int(ub)])
    # what the target's background pixels see where the source shows the foreground: the same background texture
    truth = torch.zeros(1, 2, h, w, dtype=torch.float64)
    truth[:, 0] = torch.where(t_fg, torch.tensor(uf, dtype=torch.float64), torch.tensor(ub, dtype=torch.float64))
    occ = ((cols >= x0 + int(uf - ub)) & (cols < x0)).reshape(1, 1, 1, w).expand(1, 1, h, w)
    src = (src.clamp(0, 1) ** 0.7 * 0.9 * 255).round() / 255  # a different exposure and response
    tgt = (tgt * 255).round() / 255
    return src, tgt, truth, occ


def test_census_is_invariant_to_monotone_changes(dtype, device):
    x = (texture(20, 24, 3, 0.1, 0.9)[:, :1] * 255).round().to(device, dtype) / 255  # grey 8-bit: no near-ties
    hard = census_descriptor(x, radius=2, softness=1e-5)
    changed = census_descriptor(0.3 * x.pow(0.5) + 0.05, radius=2, softness=1e-5)
    assert hard.shape == (1, 24, 20, 24)
    assert float((hard - changed).abs().mean()) < 0.01
    assert float((hard - census_descriptor(1.0 - x, radius=2, softness=1e-5)).abs().mean()) > 0.5  # not trivial


def test_match_cost_is_low_for_the_true_flow_and_high_in_occlusions(dtype, device):
    src, tgt, truth, occ = layered_pair()
    cost = match_cost(truth.to(device, dtype), src.to(device, dtype), tgt.to(device, dtype), aggregate=1).cpu()
    inner = torch.zeros_like(occ)
    inner[..., 3:-3, 3:-3] = True
    far = inner & ~F.max_pool2d(occ.double(), 11, 1, 5).bool()
    far[..., 36:76] = False  # away from the layer edges
    assert float(cost[far].mean()) < 0.05
    assert float(cost[occ & inner].mean()) > 0.25


def test_selection_moves_a_blurred_motion_boundary_back(dtype, device):
    """The coarse-to-fine solution spreads the step across a wide ramp; the census selection restores both sides
    from their interiors (the foreground is wide enough that nothing is occluded away from its left edge)."""
    src, tgt, truth, occ = layered_pair()
    ramp = truth.clone()
    cols = torch.arange(truth.shape[-1], dtype=torch.float64)
    t = ((cols - 60.0) / 24.0).clamp(0, 1)  # a ramp from u = -12 at x = 60 to -2 at x = 84 (true step at 72)
    ramp[:, 0] = torch.where(cols >= 60, -12.0 + 10.0 * t, truth[:, 0])
    out = select_flow_candidates(ramp.to(device, dtype), src.to(device, dtype), tgt.to(device, dtype),
                                 iterations=3, threshold=1.0).double().cpu()
    m = torch.zeros_like(occ)
    m[..., 3:-3, 56:88] = True
    m[..., 70:75] = False  # the census window straddles the edge there
    before, after = float(flow_epe(ramp, truth, m)), float(flow_epe(out, truth, m))
    assert before > 1.0
    assert after < 0.05 * before, (before, after)


def test_fill_gives_occluded_pixels_the_covered_surface(dtype, device):
    """The occluded background strip carries the foreground's flow (the TV bleed); the fill gives it the flow of
    the background it belongs to (similar colour), not of the dark occluder across the image edge."""
    src, tgt, truth, occ = layered_pair()
    bled = truth.clone()
    bled[:, 0][occ[:, 0]] = -12.0
    out = fill_unmatched(bled.to(device, dtype), src.to(device, dtype), tgt.to(device, dtype)).double().cpu()
    m = occ.clone()
    m[..., :3, :] = False
    m[..., -3:, :] = False
    assert float(flow_epe(bled, truth, m)) == pytest.approx(10.0)
    assert float(flow_epe(out, truth, m)) < 0.5
    # matched pixels keep their flow
    far = torch.zeros_like(occ)
    far[..., 3:-3, 5:20] = True
    assert torch.equal(out[far.expand_as(out)], bled[far.expand_as(bled)])


def test_solver_with_selection_and_fill_beats_the_plain_solver(dtype, device):
    """A displacement (10 px) too large for the coarse levels of this small image: the plain solver spreads the
    background motion over the foreground; selection (from the finer levels, where the foreground is resolved)
    and the fill recover most of it."""
    src, tgt, truth, occ = layered_pair(uf=-10.0, cell=8)
    src, tgt = src.to(device, dtype), tgt.to(device, dtype)
    m = torch.zeros_like(occ)
    m[..., 3:-3, 3:-3] = True
    plain = flow_gradient_constancy(src, tgt).double().cpu()
    better = flow_gradient_constancy(src, tgt, select_iterations=3, fill_threshold=0.1).double().cpu()
    assert better.dtype == torch.float64 and better.shape == truth.shape
    e_plain, e_better = float(flow_epe(plain, truth, m)), float(flow_epe(better, truth, m))
    assert e_plain > 2.0  # the case is hard for the plain solver
    assert e_better < 0.4 * e_plain, (e_better, e_plain)


def test_batched_equals_per_pair():
    a = layered_pair(uf=-10.0, cell=8)
    b = layered_pair(ub=-1.0, uf=-7.0, cell=8)
    src = torch.cat([a[0], b[0]]).float()
    tgt = torch.cat([a[1], b[1]]).float()
    kw = {"select_iterations": 2, "fill_threshold": 0.1, "select_levels": 2}
    both = flow_gradient_constancy(src, tgt, **kw)
    one = flow_gradient_constancy(src[1:], tgt[1:], **kw)
    assert torch.allclose(both[1:], one, atol=1e-4)


def test_new_arguments_are_checked_and_stored():
    for bad in ({"select_iterations": -1}, {"select_levels": 0}, {"select_radii": ()}, {"select_radii": (2, 0)},
                {"select_refine": -1}, {"fill_threshold": 1.0}, {"fill_threshold": -0.1}):
        with pytest.raises(ConfigError):
            FlowGradientConstancy(**bad)
        with pytest.raises(ConfigError):
            flow_gradient_constancy(torch.rand(1, 1, 16, 16), torch.rand(1, 1, 16, 16), **bad)
    cfg = FlowGradientConstancy(select_iterations=3, fill_threshold=0.1).get_config()
    assert cfg["select_iterations"] == 3 and cfg["fill_threshold"] == 0.1 and cfg["select_refine"] == 1
    assert FlowGradientConstancy().get_config()["select_iterations"] == 0  # off by default


def test_selection_with_max_cost_zero_changes_nothing():
    src, tgt, truth, _ = layered_pair()
    ramp = truth.clone()
    ramp[:, 0, :, 60:84] = -7.0
    out = select_flow_candidates(ramp.float(), src.float(), tgt.float(), threshold=1.0, max_cost=0.0)
    assert torch.equal(out, ramp.float())
    assert not torch.equal(select_flow_candidates(ramp.float(), src.float(), tgt.float(), threshold=1.0), ramp.float())
