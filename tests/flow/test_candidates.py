"""Census candidate selection and unmatched-pixel fill of flow.gradient_constancy (large displacements, occlusions)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from torchhdr.core.errors import ConfigError
from torchhdr.flow import FlowGradientConstancy, flow_epe, flow_gradient_constancy
from torchhdr.flow.candidates import (
    _DIRECTIONS,
    _box_mean_at,
    census_descriptor,
    fill_unmatched,
    match_cost,
    select_flow_candidates,
)
from torchhdr.flow.refine import flow_edges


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
    """A 6 px foreground motion: the plain solver, also with the extra warp of the accurate mode's re-solve, carries
    the foreground's flow into the background strip it occludes; the selection and the fill give the strip the
    flow of the background it belongs to."""
    src, tgt, truth, occ = layered_pair(uf=-6.0, cell=8)
    src, tgt = src.to(device, dtype), tgt.to(device, dtype)
    m = torch.zeros_like(occ)
    m[..., 3:-3, 3:-3] = True
    better = flow_gradient_constancy(src, tgt, select_iterations=2, fill_threshold=0.1).double().cpu()
    assert better.dtype == torch.float64 and better.shape == truth.shape
    for warps in (3, 4):
        plain = flow_gradient_constancy(src, tgt, warps=warps).double().cpu()
        o_plain, o_better = float(flow_epe(plain, truth, m & occ)), float(flow_epe(better, truth, m & occ))
        assert o_plain > 2.5  # the case is hard for the plain solver
        assert o_better < 0.65 * o_plain, (warps, o_better, o_plain)
        assert float(flow_epe(better, truth, m)) < float(flow_epe(plain, truth, m))


def test_batched_equals_per_pair():
    a = layered_pair(uf=-10.0, cell=8)
    b = layered_pair(ub=-1.0, uf=-7.0, cell=8)
    src = torch.cat([a[0], b[0]]).float()
    tgt = torch.cat([a[1], b[1]]).float()
    kw = {"select_iterations": 2, "fill_threshold": 0.1, "select_levels": 2}
    both = flow_gradient_constancy(src, tgt, **kw)
    one = flow_gradient_constancy(src[1:], tgt[1:], **kw)
    assert torch.allclose(both[1:], one, atol=1e-4)


@pytest.mark.parametrize("refine", [1, 0])
def test_schedule_of_the_accurate_mode(monkeypatch, refine):
    """Selection at the ``select_levels`` finest levels; the solves before a selection skip the non-local median
    where a later one follows, and only the finest level is re-solved (its median then runs)."""
    from torchhdr.flow import zimmer

    calls = []
    solve = zimmer._solve_level

    def spy(src, tgt, rel_s, rel_t, flow, cfg, runner):
        calls.append((tuple(tgt.shape[-2:]), cfg["warps"], cfg["nl_median"]))
        return solve(src, tgt, rel_s, rel_t, flow, cfg, runner)

    monkeypatch.setattr(zimmer, "_solve_level", spy)
    src, tgt, _, _ = layered_pair()
    sizes = zimmer.flow_pyramid_sizes(40, 96)
    flow_gradient_constancy(src.float(), tgt.float(), select_iterations=1, select_levels=2, select_refine=refine,
                            fill_threshold=0.1)
    expected = [(size, 3, 5) for size in reversed(sizes[2:])] + [(sizes[1], 3, 0), (sizes[0], 3, 0 if refine else 5)]
    if refine:
        expected.append((sizes[0], 1, 5))
    assert calls == expected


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


def reference_selection(flow, source, target, *, radii, iterations, census_radius=2, softness=0.01, window=17,
                        threshold=2.0, aggregate=3, max_cost=1.0, census_step=1):
    """The definition, one candidate and one image at a time: grid_sample of the channel-first source descriptor,
    cost scattered into an image and box-averaged by avg_pool2d over the tested pixels' boxes."""
    outs = []
    for i in range(flow.shape[0]):
        f, src, tgt = flow[i : i + 1], source[i : i + 1], target[i : i + 1]
        h, w = f.shape[-2:]
        ct = census_descriptor(tgt, radius=census_radius, softness=softness, step=census_step)
        cs = census_descriptor(src, radius=census_radius, softness=softness, step=census_step)
        ys, xs = torch.meshgrid(torch.arange(h, device=f.device), torch.arange(w, device=f.device), indexing="ij")
        offsets = [(0, 0)] + [(dy * r, dx * r) for r in radii for dy, dx in _DIRECTIONS]
        a = aggregate // 2
        for _ in range(iterations):
            test = flow_edges(f, window, threshold)[0, 0]
            cover = F.max_pool2d(test[None, None].to(f.dtype), aggregate, 1, a)[0, 0] > 0
            best = bc = None
            for dy, dx in offsets:
                cand = f[0][:, (ys + dy).clamp(0, h - 1), (xs + dx).clamp(0, w - 1)]
                px, py = xs + cand[0], ys + cand[1]
                grid = torch.stack([px * 2 / (w - 1) - 1, py * 2 / (h - 1) - 1], dim=-1)[None]
                samp = F.grid_sample(cs, grid, mode="bilinear", padding_mode="border", align_corners=True)[0]
                cost = (samp - ct[0]).abs().mean(0)
                cost = torch.where((px >= 0) & (px <= w - 1) & (py >= 0) & (py <= h - 1), cost, 1.0)
                cost = torch.where(cover, cost, 0.0)[None, None]
                cost = (F.avg_pool2d(cost, aggregate, 1, a, count_include_pad=False)
                        / F.avg_pool2d(cover[None, None].to(f.dtype), aggregate, 1, a, count_include_pad=False))[0, 0]
                if best is None:
                    best, bc = cand, cost
                else:
                    better = cost < bc
                    bc, best = torch.where(better, cost, bc), torch.where(better, cand, best)
            f = torch.where((test & (bc <= max_cost))[None, None], best[None], f)
        outs.append(f)
    return torch.cat(outs)


@pytest.mark.parametrize("aggregate, census_step", [(3, 1), (1, 1), (5, 2)])
def test_selection_equals_the_per_candidate_definition(dtype, device, aggregate, census_step):
    """The grouped, flattened implementation (candidates sampled together, box means of the scattered costs at the
    tested pixels) gives the flow of the direct definition, for any grouping, batched as per image."""
    a, b = layered_pair(), layered_pair(ub=-1.0, uf=-7.0, cell=8)
    src = torch.cat([a[0], b[0]]).to(device, dtype)
    tgt = torch.cat([a[1], b[1]]).to(device, dtype)
    flow = torch.cat([a[2], b[2]]).clone()
    cols = torch.arange(flow.shape[-1], dtype=torch.float64)
    flow[0, 0] = torch.where(cols >= 60, -12.0 + 10.0 * ((cols - 60.0) / 24.0).clamp(0, 1), flow[0, 0])
    flow[1, 0, :, 50:70] = -4.0  # a different tested area: the two images have different numbers of pixels
    flow[:, 1] = 0.3 * torch.sin(cols / 7.0)  # sub-pixel vertical flow: bilinear sampling in both directions
    flow = flow.to(device, dtype)
    kw = {"radii": (1, 3, 8), "iterations": 2, "threshold": 1.0, "aggregate": aggregate, "census_step": census_step}
    ref = reference_selection(flow, src, tgt, **kw)
    for chunk in (1 << 23, 2000):
        out = select_flow_candidates(flow, src, tgt, chunk_elements=chunk, **kw)
        assert out.dtype == dtype and out.device == flow.device
        assert torch.allclose(out, ref, atol=1e-6), float((out - ref).abs().max())
    assert not torch.allclose(ref, flow)  # the case changes flows
    one = select_flow_candidates(flow[1:], src[1:], tgt[1:], **kw)
    assert torch.equal(one, select_flow_candidates(flow, src, tgt, **kw)[1:])


def test_box_mean_at_equals_avg_pool_of_the_scattered_values(dtype, device):
    g = torch.Generator().manual_seed(5)
    b, h, w = 2, 9, 13
    stored = torch.rand(b, h, w, generator=g) < 0.6
    pixels = stored.reshape(-1).nonzero()[:, 0]
    values = torch.rand(3, pixels.numel(), generator=g, dtype=torch.float64).to(device, dtype)
    pixels = torch.cat([pixels, torch.tensor([b * h * w])]).to(device)  # one discarded (padding) slot
    values = torch.cat([values, torch.full_like(values[:, :1], 7.0)], dim=1)
    at = torch.arange(b * h * w, device=device)
    for size in (1, 3, 5):
        image = torch.zeros(3, b * h * w, dtype=dtype, device=device)
        image[:, pixels[:-1]] = values[:, :-1]
        pooled = F.avg_pool2d(image.reshape(3 * b, 1, h, w), size, 1, size // 2, count_include_pad=False)
        got = _box_mean_at(values, pixels, at, (b, h, w), size)
        assert torch.allclose(got, pooled.reshape(3, -1), atol=1e-6 if dtype == torch.float32 else 1e-12)


def test_sparse_census_is_the_even_offsets_of_the_full_one(dtype, device):
    x = (texture(16, 20, 4, 0.1, 0.9)[:, :1] * 255).round().to(device, dtype) / 255  # grey: no near-ties
    full = census_descriptor(x, radius=2)
    sparse = census_descriptor(x, radius=2, step=2)
    offsets = [(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3) if (dy, dx) != (0, 0)]
    even = [i for i, (dy, dx) in enumerate(offsets) if dy % 2 == 0 and dx % 2 == 0]
    assert sparse.shape == (1, 8, 16, 20)
    assert torch.equal(sparse, full[:, even])
    hard = census_descriptor(x, radius=2, step=2, softness=1e-5)
    assert float((hard - census_descriptor(x.pow(2.2) * 0.5, radius=2, step=2, softness=1e-5)).abs().mean()) < 0.01


def test_flow_edges_equal_the_pooled_definition(dtype, device):
    """The doubling window maxima give exactly the square max-pool range test (clipped windows at the borders)."""
    g = torch.Generator().manual_seed(2)
    flow = (torch.randn(2, 2, 11, 23, generator=g, dtype=torch.float64) * 3).to(device, dtype)
    flow[0, :, 4:, 9:] += 6.0  # a motion boundary
    for size in (1, 3, 5, 9, 17, 31):
        hi = F.max_pool2d(flow, size, stride=1, padding=size // 2)
        lo = -F.max_pool2d(-flow, size, stride=1, padding=size // 2)
        for threshold in (0.5, 2.0, 8.0):
            expected = ((hi - lo) > threshold).any(1, keepdim=True)
            assert torch.equal(flow_edges(flow, size, threshold), expected), (size, threshold)
    assert 0 < float(flow_edges(flow, 5, 8.0).float().mean()) < 1


@pytest.mark.parametrize("step", [1, 2])
def test_census_equals_its_definition_batched(dtype, device, step):
    """Each channel is the sigmoid of the replicated-border shifted difference of the channel mean, per image of a
    batch (the channels are written in place into one tensor)."""
    x = torch.cat([texture(11, 14, 6, 0.1, 0.9), texture(11, 14, 7, 0.2, 0.8)]).to(device, dtype)
    got = census_descriptor(x, radius=2, softness=0.05, step=step)
    g = x.mean(1, keepdim=True)
    ys, xs = torch.meshgrid(torch.arange(11, device=device), torch.arange(14, device=device), indexing="ij")
    want = [torch.sigmoid((g[..., (ys + dy).clamp(0, 10), (xs + dx).clamp(0, 13)] - g) / 0.05)
            for dy in range(-2, 3) for dx in range(-2, 3) if (dy, dx) != (0, 0) and not (dy % step or dx % step)]
    assert got.shape == (2, len(want), 11, 14) and got.dtype == dtype
    assert torch.allclose(got, torch.cat(want, dim=1), atol=1e-6)
    assert not torch.allclose(got[0], got[1])
