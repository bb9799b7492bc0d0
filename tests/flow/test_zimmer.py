"""flow.gradient_constancy: exposure-invariant variational optical flow (Zimmer et al. 2011)."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from torchhdr.core.errors import (
    ConfigError,
    DeviceError,
    DTypeError,
    ShapeError,
    ValueRangeError,
)
from torchhdr.flow import (
    FlowGradientConstancy,
    flow_epe,
    flow_gradient_constancy,
    flow_pyramid_sizes,
    flow_to_reference,
    warp_flow,
)

H, W = 48, 64
FAST = dict(warps=3, fixed_point_iterations=2, sor_iterations=6)  # the defaults, spelled out


def scene(h: int = H, w: int = W, channels: int = 3, seed: int = 0) -> torch.Tensor:
    """Smooth random texture (1, C, h, w) in linear units within [0.05, 0.6]: band-limited noise."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(1, channels, h // 4 + 3, w // 4 + 3, generator=g, dtype=torch.float64)
    x = F.interpolate(x, size=(h + 12, w + 12), mode="bicubic", align_corners=False)[..., 6:-6, 6:-6]
    x = (x - x.amin()) / (x.amax() - x.amin())
    return 0.05 + 0.55 * x


def expose(rad: torch.Tensor, gain: float, gamma: float = 2.2) -> torch.Tensor:
    """8-bit LDR frame of linear ``rad`` at ``gain`` through a gamma response."""
    return torch.round((rad * gain).clamp(0, 1).pow(1 / gamma) * 255) / 255


def translation(dx: float, dy: float, h: int = H, w: int = W) -> torch.Tensor:
    f = torch.zeros(1, 2, h, w, dtype=torch.float64)
    f[:, 0], f[:, 1] = dx, dy
    return f


def pair(truth: torch.Tensor, stops: float = 0.0, seed: int = 0):
    """(source, target, inside): target(p) = source(p + truth(p)), target ``stops`` darker."""
    rad = scene(seed=seed)
    rad_t, inside = warp_flow(rad, truth)
    return expose(rad, 1.0), expose(rad_t, 2.0 ** (-stops)), inside


def interior(mask: torch.Tensor, margin: int = 4) -> torch.Tensor:
    m = mask.clone()
    m[..., :margin, :] = False
    m[..., -margin:, :] = False
    m[..., :, :margin] = False
    m[..., :, -margin:] = False
    return m


def test_identical_frames_give_zero_flow(device, dtype):
    img = expose(scene(), 1.0).to(device, dtype)
    flow = flow_gradient_constancy(img, img.clone(), **FAST)
    assert flow.shape == (1, 2, H, W) and flow.dtype == dtype and flow.device.type == device.type
    assert float(flow.abs().max()) < 1e-4


@pytest.mark.parametrize("shift", [(1.5, -0.75), (-3.0, 2.25)])
def test_known_translation_is_recovered(device, dtype, shift):
    truth = translation(*shift)
    src, tgt, inside = pair(truth)
    flow = flow_gradient_constancy(src.to(device, dtype), tgt.to(device, dtype), **FAST)
    epe = float(flow_epe(flow.double().cpu(), truth, interior(inside)))
    assert epe < 0.1, epe


def test_exposure_invariance(device, dtype):
    """A 2.5-stop darker target gives the same flow as the equally exposed pair (and both are right)."""
    truth = translation(2.0, -1.25)
    src, tgt_same, inside = pair(truth, stops=0.0)
    _, tgt_dark, _ = pair(truth, stops=2.5)
    m = interior(inside)
    f_same = flow_gradient_constancy(src.to(device, dtype), tgt_same.to(device, dtype), **FAST).double().cpu()
    f_dark = flow_gradient_constancy(src.to(device, dtype), tgt_dark.to(device, dtype), **FAST).double().cpu()
    assert float(flow_epe(f_dark, truth, m)) < 0.15
    assert float(flow_epe(f_dark, f_same, m)) < 0.1
    # a brightness-constancy method would fail here: check the change is substantial
    assert float((tgt_dark - tgt_same).abs().mean()) > 0.15


def test_smooth_flow_across_exposures(dtype):
    """Non-rigid smooth flow (up to ~3 px) with a 2-stop exposure change."""
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64),
                            indexing="ij")
    truth = torch.stack([2.5 * torch.sin(2 * math.pi * xs / W), 1.5 * torch.cos(2 * math.pi * ys / H)])[None]
    src, tgt, inside = pair(truth, stops=2.0, seed=1)
    flow = flow_gradient_constancy(src.to(dtype=dtype), tgt.to(dtype=dtype), **FAST)
    epe = float(flow_epe(flow.double(), truth, interior(inside)))
    assert epe < 0.2, epe
    assert float(flow_epe(torch.zeros_like(truth), truth, interior(inside))) > 1.5  # the flow is not trivial


def test_warp_with_estimated_flow_reconstructs_target(dtype):
    truth = translation(-2.5, 1.75)
    src, tgt, inside = pair(truth, seed=2)
    flow = flow_gradient_constancy(src.to(dtype=dtype), tgt.to(dtype=dtype), **FAST)
    warped, valid = warp_flow(src.to(dtype=dtype), flow)
    m = interior(inside & valid).expand_as(warped)
    err_est = (warped - tgt.to(dtype=dtype)).abs()[m].mean()
    err_none = (src - tgt).abs()[m].mean()
    true_warped, _ = warp_flow(src, truth)
    err_true = (true_warped - tgt).abs()[m].mean()
    assert float(err_est) < 0.01 and float(err_est) < 2.0 * float(err_true) + 2e-3
    assert float(err_none) > 5 * float(err_est)


def test_batched_equals_per_pair(dtype):
    pairs = [pair(translation(1.0, 0.5), seed=0), pair(translation(-1.5, 1.0), stops=1.0, seed=3)]
    src = torch.cat([p[0] for p in pairs]).to(dtype)
    tgt = torch.cat([p[1] for p in pairs]).to(dtype)
    both = flow_gradient_constancy(src, tgt, **FAST)
    for i in range(2):
        one = flow_gradient_constancy(src[i : i + 1], tgt[i : i + 1], **FAST)
        tol = 1e-4 if dtype == torch.float32 else 1e-9
        assert torch.allclose(both[i : i + 1], one, atol=tol), float((both[i : i + 1] - one).abs().max())


def test_deterministic_and_inputs_untouched():
    src, tgt, _ = pair(translation(1.0, -1.0))
    src0, tgt0 = src.clone(), tgt.clone()
    a = flow_gradient_constancy(src.float(), tgt.float(), **FAST)
    b = flow_gradient_constancy(src.float(), tgt.float(), **FAST)
    assert torch.equal(a, b)
    assert torch.equal(src, src0) and torch.equal(tgt, tgt0)


def test_grey_and_empty_batch():
    src, tgt, inside = pair(translation(1.0, 0.5))
    flow = flow_gradient_constancy(src.mean(1, keepdim=True), tgt.mean(1, keepdim=True), **FAST)
    assert float(flow_epe(flow.double(), translation(1.0, 0.5), interior(inside))) < 0.15
    empty = torch.zeros(0, 3, H, W)
    assert flow_gradient_constancy(empty, empty).shape == (0, 2, H, W)


def test_stack_wrapper_and_module(dtype):
    t1, t2 = translation(1.0, -0.5), translation(-2.0, 1.0)
    rad = scene()
    ref = expose(rad, 0.5)
    # frame n shows the scene such that ref(p) = frame_n(p + t_n): frame_n = rad warped by -t_n (translation)
    f0 = expose(warp_flow(rad, -t1)[0], 1.0)
    f2 = expose(warp_flow(rad, -t2)[0], 0.25)
    stack = torch.stack([f0, ref, f2], dim=1).to(dtype)
    flows = flow_to_reference(stack, **FAST)
    assert flows.shape == (1, 3, 2, H, W) and flows.dtype == dtype
    assert float(flows[:, 1].abs().max()) == 0.0
    m = interior(torch.ones(1, 1, H, W, dtype=torch.bool), 6)
    assert float(flow_epe(flows[:, 0].double(), t1, m)) < 0.15
    assert float(flow_epe(flows[:, 2].double(), t2, m)) < 0.15
    pair0 = flow_gradient_constancy(stack[:, 0], stack[:, 1], **FAST)
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    assert torch.allclose(pair0, flows[:, 0], atol=tol)
    op = FlowGradientConstancy(**FAST)
    assert torch.allclose(op(stack), flows, atol=tol)
    assert op.get_config()["warps"] == 3 and "alpha=" in op.extra_repr()
    last = flow_to_reference(stack, reference=-1, **FAST)
    assert float(last[:, 2].abs().max()) == 0.0 and float(last[:, 0].abs().max()) > 0.5


def test_pyramid_sizes():
    sizes = flow_pyramid_sizes(100, 200, pyramid_factor=0.75, min_size=16)
    assert sizes[0] == (100, 200) and min(sizes[-1]) >= 16
    assert all(a[0] > b[0] for a, b in zip(sizes, sizes[1:]))
    assert len(flow_pyramid_sizes(100, 200, pyramid_factor=0.5, min_size=16, max_levels=2)) == 2
    assert flow_pyramid_sizes(8, 8, min_size=16) == [(8, 8)]


def test_bad_inputs():
    img = torch.rand(1, 3, 16, 16)
    with pytest.raises(ShapeError, match="one shape"):
        flow_gradient_constancy(img, torch.rand(1, 3, 16, 17))
    with pytest.raises(ShapeError, match=r"\(B, C, H, W\)"):
        flow_gradient_constancy(img[0], img[0])
    with pytest.raises(DTypeError, match="floating-point"):
        flow_gradient_constancy((img * 255).to(torch.uint8), img)
    with pytest.raises(ValueRangeError, match="<= 1"):
        flow_gradient_constancy(img * 2, img)
    with pytest.raises(ConfigError, match="pyramid_factor.*0.5, 0.95"):
        flow_gradient_constancy(img, img, pyramid_factor=0.3)
    with pytest.raises(ConfigError, match="omega"):
        flow_gradient_constancy(img, img, omega=2.0)
    with pytest.raises(ConfigError, match="warps"):
        flow_gradient_constancy(img, img, warps=0)
    with pytest.raises(ConfigError, match="alpha"):
        FlowGradientConstancy(alpha=-1.0)
    with pytest.raises(ConfigError, match="reference"):
        flow_to_reference(torch.rand(1, 2, 1, 16, 16), reference=5)
    with pytest.raises(ShapeError, match=r"\(B, N, C, H, W\)"):
        flow_to_reference(img)
    if torch.cuda.is_available():
        with pytest.raises(DeviceError):
            flow_gradient_constancy(img, img.cuda())


@pytest.mark.slow
def test_compiled_solver_matches_eager():
    """torch.compile of the SOR sweeps (slow: compilation) gives the eager flow within float tolerance."""
    src, tgt, _ = pair(translation(1.5, -1.0), stops=1.0)
    eager = flow_gradient_constancy(src.float(), tgt.float(), **FAST)
    compiled = flow_gradient_constancy(src.float(), tgt.float(), compile=True, **FAST)
    assert float((compiled - eager).abs().max()) < 1e-3


def test_pipeline_flow_then_warp_aligns_frames():
    """flow.gradient_constancy -> align.warp (transform: flow) aligns a shifted, darker frame with the reference."""
    from torchhdr.pipeline import Pipeline

    t = translation(1.5, -1.0)
    rad = scene()
    ref = expose(rad, 0.5)
    moved = expose(warp_flow(rad, -t)[0], 1.0)  # ref(p) ~ moved(p + t) up to exposure
    stack = torch.stack([moved, ref], dim=1).float()
    cfg = {"version": 1, "inputs": ["images"],
           "steps": [{"op": "flow.gradient_constancy", "args": {"reference": 1, **FAST}},
                     {"op": "align.warp", "args": {"transform": "flow"}}],
           "outputs": ["images", "mask", "flow"]}
    out = Pipeline.from_config(cfg)({"images": stack})
    m = interior(torch.ones(1, 1, H, W, dtype=torch.bool), 6)
    assert float(flow_epe(out["flow"][:, 0].double(), t, m)) < 0.15
    assert out["mask"].shape == (1, 2, 1, H, W) and bool(out["mask"][:, 1].all())
    aligned = expose(rad, 1.0).float()  # what the moved frame looks like in the reference view
    err = (out["images"][:, 0] - aligned).abs()[m.expand(1, 3, H, W)].mean()
    assert float(err) < 0.01


def test_accurate_preset_resolves_to_the_selection_settings():
    from torchhdr.pipeline.config import load_config

    cfg = load_config({"version": 1, "name": "t", "inputs": ["images"], "outputs": ["flow"],
                       "steps": [{"op": "flow.gradient_constancy", "preset": "accurate", "args": {"warps": 2}}]})
    assert cfg["steps"][0]["args"] == {"select_iterations": 2, "fill_threshold": 0.1, "warps": 2}
    over = load_config({"version": 1, "name": "t", "inputs": ["images"], "outputs": ["flow"],
                        "steps": [{"op": "flow.gradient_constancy", "preset": "accurate", "args": {"warps": 4}}]})
    assert over["steps"][0]["args"]["warps"] == 4  # step args override the preset
    x = torch.rand(1, 2, 3, 24, 32, generator=torch.Generator().manual_seed(0))
    op = FlowGradientConstancy(**cfg["steps"][0]["args"])
    assert torch.equal(op(x), flow_to_reference(x, select_iterations=2, fill_threshold=0.1, warps=2))
