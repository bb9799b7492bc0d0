"""fusion.mertens: Mertens et al. 2007 exposure fusion; the `opencv` preset against cv2.MergeMertens on real data."""

from __future__ import annotations

import math
import pathlib

import numpy as np
import pytest
import torch
import yaml

from tests.conftest import DATA
from torchhdr.core.errors import (
    ConfigError,
    DeviceError,
    DTypeError,
    ShapeError,
    ValueRangeError,
)
from torchhdr.fusion import FuseMertens, MertensWeights, fuse_mertens, mertens_weights
from torchhdr.pipeline import Pipeline, build_op
from torchhdr.pipeline.config import CONFIG_DIR
from torchhdr.testing import synthetic_stack

OPENCV = yaml.safe_load((CONFIG_DIR / "ops" / "fusion" / "opencv.yaml").read_text())["args"]


@pytest.fixture(scope="module")
def stack():
    return synthetic_stack(frames=3, height=48, width=64, bits=8, generator=11)


# ---------------------------------------------------------------------------------------------- the weights


def _reference_weights(x: np.ndarray, wc=1.0, ws=1.0, we=1.0, sigma=0.2) -> np.ndarray:
    """The paper's measures written out in float64 numpy, (N, C, H, W) -> (N, H, W), BT.601 grey."""
    grey = 0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]
    p = np.pad(grey, ((0, 0), (1, 1), (1, 1)), mode="reflect")
    lap = p[:, :-2, 1:-1] + p[:, 2:, 1:-1] + p[:, 1:-1, :-2] + p[:, 1:-1, 2:] - 4 * grey
    sat = x.std(axis=1)
    well = np.exp(-((x - 0.5) ** 2) / (2 * sigma**2)).prod(axis=1)
    w = np.abs(lap) ** wc * sat**ws * well**we + 1e-12
    return w / w.sum(axis=0)


@pytest.mark.parametrize("exps", [(1.0, 1.0, 1.0), (2.0, 1.5, 0.5), (1.0, 0.0, 0.0)])  # exponents < 1 on contrast or
# saturation would amplify float rounding noise in flat or grey regions (exact zeros) above the 1e-12 floor
def test_weights_follow_the_paper(stack, exps):
    x = stack.images.double()
    w = mertens_weights(x, contrast=exps[0], saturation=exps[1], exposedness=exps[2])
    ref = _reference_weights(x[0].numpy(), *exps)
    assert w.shape == (1, 3, 1, 48, 64) and w.dtype == torch.float64
    # contrast alone: float64 rounding noise (~1e-17) of exactly-zero Laplacians sits next to the 1e-12 floor, so
    # flat pixels of equal weight 1/3 may read 1/3 +- 1e-5; with saturation in the product the noise vanishes
    tol = 1e-4 if exps[1] == 0.0 else 1e-9
    np.testing.assert_allclose(w[0, :, 0].numpy(), ref, atol=tol)


def test_weights_normalised_and_masks_zero_them(stack, device, dtype):
    x = stack.images.to(device, dtype)
    w = mertens_weights(x)
    assert w.dtype == dtype and w.device.type == device.type
    assert torch.allclose(w.sum(dim=1), torch.ones_like(w[:, 0]), atol=1e-6) and bool((w >= 0).all())
    mask = torch.rand(1, 3, 1, 48, 64, generator=torch.Generator().manual_seed(5)) > 0.4
    mask[:, :, :, :4, :4] = False  # no valid frame at all there
    mask = mask.to(device)
    wm = mertens_weights(x, mask)
    assert bool((wm[~mask] == 0).all())
    some = mask.any(dim=1)
    total = wm.sum(dim=1)
    assert torch.allclose(total[some], torch.ones_like(total[some]), atol=1e-6)
    assert bool((total[~some] == 0).all())
    # masked values are never read: where frames are valid, the weights are those of the stack whose masked pixels
    # hold the mean of the frames valid there, renormalised over the valid frames, whatever the masked pixels hold
    mf = mask.to(dtype)
    filled = torch.where(mask, x, (x * mf).sum(dim=1, keepdim=True) / mf.sum(dim=1, keepdim=True).clamp_min(1))
    ren = torch.where(mask, mertens_weights(filled), torch.zeros_like(w))
    ren = ren / ren.sum(dim=1, keepdim=True).clamp_min(1e-30)
    assert torch.allclose(wm, ren, atol=1e-5)
    junk = torch.where(mask, x, torch.rand(x.shape, generator=torch.Generator().manual_seed(6)).to(device, dtype))
    assert torch.equal(mertens_weights(junk, mask), wm)


@pytest.mark.parametrize(
    "kw",
    [{}, OPENCV, {"contrast": 2.0, "saturation": 0.5, "exposedness": 1.0, "grey": "mean"}],
    ids=["paper", "opencv", "exps"],
)
def test_fast_weights_equal_the_autograd_path(kw, device, monkeypatch):
    """Without autograd the weights run in reused buffers (the opencv grey as two fused float32 adds where ATen's
    add is a fused multiply-add, the saturation floored at tiny before its sqrt, the last product fused with
    + eps): bit-identical to the autograd path, grey and clipped pixels (exact-zero saturation and contrast)
    included, and so is the float64 route for the grey."""
    from torchhdr.fusion import mertens as mod

    g = torch.Generator().manual_seed(12)
    x = (torch.rand(1, 3, 3, 45, 70, generator=g) * 255).round() / 255
    x[..., :10, :20] = x[..., :1, :10, :20]  # grey pixels: R = G = B
    x[:, 0, :, 30:, 50:] = 0.0  # clipped
    x[:, 2, :, 30:, 50:] = 1.0
    x = x.to(device)
    mask = (torch.rand(1, 3, 1, 45, 70, generator=g) > 0.2).to(device)
    wkw = {k: v for k, v in kw.items() if k not in ("levels", "clip")}
    slow = mertens_weights(x.clone().requires_grad_(True), mask, **wkw).detach()
    with torch.no_grad():
        assert torch.equal(mertens_weights(x, mask, **wkw), slow)
        monkeypatch.setattr(mod, "_fused_add", lambda dev: False)
        assert torch.equal(mertens_weights(x, mask, **wkw), slow)
    fast_out = fuse_mertens(x, mask, **kw)
    slow_out = fuse_mertens(x.clone().requires_grad_(True), mask, **kw).detach()
    assert float((fast_out - slow_out).abs().max()) <= 1e-6


def test_exponent_zero_switches_a_measure_off(stack):
    x = stack.images
    w_flat = mertens_weights(x, contrast=0.0, saturation=0.0, exposedness=0.0)
    assert torch.allclose(w_flat, torch.full_like(w_flat, 1 / 3))
    # well-exposedness alone prefers the frame closest to mid grey
    w = mertens_weights(x, contrast=0.0, saturation=0.0)
    dist = ((x - 0.5) ** 2).sum(dim=2, keepdim=True)
    best = dist.argmin(dim=1)
    assert bool((w.argmax(dim=1) == best).float().mean() > 0.99)


# ---------------------------------------------------------------------------------------------- fusion


def test_fusing_copies_of_one_image_returns_it(device, dtype):
    img = torch.rand(2, 1, 3, 37, 53, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    x = img.expand(2, 4, 3, 37, 53).to(device, dtype)
    for kw in ({}, OPENCV):
        out = fuse_mertens(x, **kw)
        assert out.shape == (2, 3, 37, 53) and out.dtype == dtype and out.device.type == device.type
        assert float((out - img[:, 0].to(device, dtype)).abs().max()) <= 1e-5


@pytest.mark.parametrize("h,w", [(97, 61), (1, 9), (2, 2), (16, 1)])
def test_odd_and_tiny_sizes(h, w):
    x = torch.rand(1, 3, 3, h, w, generator=torch.Generator().manual_seed(h + w))
    out = fuse_mertens(x)
    assert out.shape == (1, 3, h, w) and bool(torch.isfinite(out).all())
    assert float(out.min()) >= 0 and float(out.max()) <= 1


def test_fusion_brings_detail_from_every_exposure(stack):
    """Against ground truth: the fused image is well exposed where at least one frame is, and it keeps the
    scene's ordering of brightness (it is not any single frame)."""
    x = stack.images
    out = fuse_mertens(x)
    well = ((x > 0.1) & (x < 0.9)).all(dim=2, keepdim=True).any(dim=1)[:, 0]
    y = out.mean(dim=1)
    assert float(((y > 0.05) & (y < 0.95))[well].float().mean()) > 0.98
    rad = stack.radiance.mean(dim=1).log().flatten()
    yy = y.flatten()
    r = torch.corrcoef(torch.stack([rad.double(), yy.double()]))[0, 1]
    assert float(r) > 0.9
    for k in range(3):
        assert float((out - x[:, k]).abs().mean()) > 0.01


def test_clip_and_opencv_preset_differ_only_by_clipping_and_weights(stack):
    x = stack.images
    raw = fuse_mertens(x, clip=False)
    assert torch.allclose(fuse_mertens(x), raw.clamp(0, 1))


def test_batched_equals_per_stack():
    g = torch.Generator().manual_seed(7)
    x = torch.rand(3, 3, 3, 41, 30, generator=g)
    mask = torch.rand(3, 3, 1, 41, 30, generator=g) > 0.2
    out = fuse_mertens(x, mask)
    for b in range(3):
        assert torch.allclose(out[b : b + 1], fuse_mertens(x[b : b + 1], mask[b : b + 1]), atol=1e-6)
    assert fuse_mertens(x[:0]).shape == (0, 3, 41, 30)


def test_grey_frames(stack):
    x = stack.images.mean(dim=2, keepdim=True)
    out = fuse_mertens(x)
    assert out.shape == (1, 1, 48, 64)
    w = mertens_weights(x)
    assert torch.allclose(w.sum(dim=1), torch.ones(1, 1, 48, 64), atol=1e-6)


def test_differentiable():
    x = torch.rand(1, 2, 3, 8, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(8))
    x = (0.1 + 0.8 * x).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: fuse_mertens(t, levels=2, clip=False), (x,))
    m = torch.ones(1, 2, 1, 8, 6, dtype=torch.bool)
    m[:, 0, :, :, :2] = False
    assert torch.autograd.gradcheck(lambda t: fuse_mertens(t, m, levels=2, clip=False), (x,))
    grad = torch.autograd.grad(fuse_mertens(x, m, levels=2, clip=False).sum(), x)[0]
    assert bool((grad[:, 0, :, :, :2] == 0).all())  # masked values are never read


@pytest.mark.parametrize("kw", [{}, OPENCV], ids=["paper", "opencv"])
def test_gradient_finite_at_grey_pixels(kw):
    """Grey pixels (R = G = B) have exactly zero saturation, where sqrt's slope is infinite: the floor at tiny
    keeps the gradient finite (it was NaN)."""
    g = torch.Generator().manual_seed(3)
    x = (torch.rand(1, 3, 3, 10, 12, generator=g) * 255).round() / 255
    x[..., :5, :6] = x[..., :1, :5, :6]
    x.requires_grad_(True)
    grad = torch.autograd.grad(fuse_mertens(x, **kw).sum(), x)[0]
    assert bool(torch.isfinite(grad).all())


def test_module_equals_function_and_config(stack):
    import inspect

    x = stack.images
    op = FuseMertens(**OPENCV)
    assert op.op_name == "fusion.mertens" and op.get_config() == OPENCV
    assert torch.equal(op(x), fuse_mertens(x, **OPENCV))
    fn_kw = [p.name for p in inspect.signature(fuse_mertens).parameters.values() if p.kind == p.KEYWORD_ONLY]
    assert list(op.get_config()) == fn_kw and list(FuseMertens().get_config()) == fn_kw
    assert torch.equal(build_op("fusion.mertens", {"exposedness": 0.0})(x), fuse_mertens(x, exposedness=0.0))


def test_weights_module_equals_function_and_feeds_the_blend(stack):
    """fusion.mertens_weights: the module form of mertens_weights (config = the function's keywords, masks
    respected); blending its output reproduces fuse_mertens, so the maps are the weights the fusion uses."""
    import inspect

    from torchhdr.fusion import laplacian_blend

    x = stack.images
    args = {k: v for k, v in OPENCV.items() if k not in ("levels", "clip")}
    op = MertensWeights(**args)
    assert op.op_name == "fusion.mertens_weights" and op.get_config() == args
    fn_kw = [p.name for p in inspect.signature(mertens_weights).parameters.values() if p.kind == p.KEYWORD_ONLY]
    assert list(op.get_config()) == fn_kw
    w = op(x)
    assert torch.equal(w, mertens_weights(x, **args))
    assert torch.allclose(laplacian_blend(x, w), fuse_mertens(x, **OPENCV), atol=1e-6)
    m = torch.ones(1, 3, 1, 48, 64, dtype=torch.bool)
    m[:, 0, :, :10] = False
    wm = build_op("fusion.mertens_weights", {"exposedness": 0.0})(x, m)
    assert bool((wm[:, 0, :, :10] == 0).all()) and torch.allclose(wm.sum(1), torch.ones(1, 1, 48, 64))
    assert MertensWeights(grey=(0.2, 0.7, 0.1)).get_config()["grey"] == [0.2, 0.7, 0.1]  # YAML-friendly
    with pytest.raises(ConfigError, match="grey"):
        MertensWeights(grey="nope")


def test_pipeline_config_runs(stack):
    pipe = Pipeline.from_config("fuse_mertens")
    out = pipe({"images": stack.images})
    assert torch.allclose(out["ldr"], fuse_mertens(stack.images))


def test_inputs_not_modified(stack):
    x = stack.images.clone()
    m = torch.ones(1, 3, 1, 48, 64, dtype=torch.bool)
    fuse_mertens(x, m, **OPENCV)
    mertens_weights(x, m)
    assert torch.equal(x, stack.images) and bool(m.all())


def test_bad_inputs_raise_typed_errors(stack):
    x = stack.images
    with pytest.raises(DTypeError, match="uint8"):
        fuse_mertens((x * 255).to(torch.int16))
    with pytest.raises(DTypeError, match="uint8"):
        mertens_weights((x * 255).to(torch.int32))
    with pytest.raises(ShapeError, match=r"\(B, N, C, H, W\)"):
        fuse_mertens(x[0])
    with pytest.raises(ShapeError, match="C = 1"):
        fuse_mertens(torch.rand(1, 2, 4, 8, 8))
    with pytest.raises(ValueRangeError, match="<= 1"):
        fuse_mertens(x * 2)
    with pytest.raises(DTypeError, match="bool"):
        fuse_mertens(x, torch.ones(1, 3, 1, 48, 64))
    with pytest.raises(ShapeError, match="broadcastable"):
        fuse_mertens(x, torch.ones(1, 2, 1, 48, 64, dtype=torch.bool))
    with pytest.raises(ConfigError, match="contrast"):
        FuseMertens(contrast=-1.0)
    with pytest.raises(ConfigError, match="sigma"):
        fuse_mertens(x, sigma=0.0)
    with pytest.raises(ConfigError, match="grey"):
        FuseMertens(grey="luma")
    with pytest.raises(ConfigError, match="arithmetic"):
        FuseMertens(arithmetic="fast")
    with pytest.raises(ConfigError, match="levels"):
        FuseMertens(levels=0)
    with pytest.raises(ConfigError, match="clip"):
        FuseMertens(clip="yes")
    if torch.cuda.is_available():
        with pytest.raises(DeviceError):
            fuse_mertens(x, torch.ones(1, 3, 1, 48, 64, dtype=torch.bool, device="cuda"))


# ---------------------------------------------------------------------------------------------- the one-pass path

PAPER_EXPS = {"contrast": 2.0, "saturation": 0.5, "exposedness": 1.0, "grey": "mean"}


@pytest.mark.parametrize("kw", [{}, OPENCV, PAPER_EXPS], ids=["paper", "opencv", "exps"])
@pytest.mark.parametrize("chunk,h,w", [(None, 97, 61), (1, 70, 133), (700, 133, 70), (None, 200, 330)])
def test_one_pass_top_level_equals_the_autograd_path(monkeypatch, kw, chunk, h, w, device):
    """Without autograd the full-size level (weights, both first reductions and the whole Laplacian term) is one
    pass over chunks of rows, the weights living in a window of rows that is never stored whole; any chunk size,
    odd or even size, masks and batches give the autograd path's result (a 2-row chunk makes every lagged step
    cross a chunk boundary)."""
    from torchhdr.fusion import mertens as mod

    if chunk is not None:
        monkeypatch.setattr(mod, "_CHUNK_PIXELS", chunk)
    g = torch.Generator().manual_seed(h + w)
    x = ((torch.rand(2, 3, 3, h, w, generator=g) * 255).round() / 255).to(device)
    mask = (torch.rand(2, 3, 1, h, w, generator=g) > 0.2).to(device)
    per_channel = (torch.rand(2, 3, 3, h, w, generator=g) > 0.1).to(device)  # valid where all channels are
    shared = mask[:1]  # (1, N, 1, H, W): broadcast over the batch
    for m in (None, mask, per_channel, shared):
        fast = fuse_mertens(x, m, **kw)
        slow = fuse_mertens(x.clone().requires_grad_(True), m, **kw).detach()
        assert float((fast - slow).abs().max()) <= 1e-6
        x64 = x.double()
        fast64 = fuse_mertens(x64, m, **kw)
        slow64 = fuse_mertens(x64.clone().requires_grad_(True), m, **kw).detach()
        assert fast64.dtype == torch.float64  # (the opencv arithmetic computes in float32)
        assert float((fast64 - slow64).abs().max()) <= (1e-6 if kw is OPENCV else 1e-12)


@pytest.mark.parametrize("kw", [{}, OPENCV, PAPER_EXPS], ids=["paper", "opencv", "exps"])
@pytest.mark.parametrize("h,w", [(97, 61), (9, 900), (5, 7), (200, 330)])
def test_uint8_codes_equal_their_float_frames(kw, h, w, device):
    """8-bit frames z (what cv2.MergeMertens is given) are taken as they are: the result is bit-identical to
    fusing the float32 frames they stand for (z / 255; for the opencv arithmetic OpenCV's levels
    z * float32(1/255)), on the one-pass path (converted chunk by chunk, never whole) and on small images."""
    from torchhdr.fusion.mertens import _f32

    g = torch.Generator().manual_seed(h * w)
    z = torch.randint(0, 256, (2, 3, 3, h, w), generator=g, dtype=torch.uint8).to(device)
    z[:, :, :, : h // 2, : w // 3] = z[:, :1, :1, : h // 2, : w // 3]  # flat grey regions (zero measures)
    mask = (torch.rand(2, 3, 1, h, w, generator=g) > 0.2).to(device)
    x = z.float() * _f32(1.0 / 255.0) if kw is OPENCV else z.float() / 255.0
    for m in (None, mask):
        out = fuse_mertens(z, m, **kw)
        assert out.dtype == torch.float32 and out.shape == (2, 3, h, w)
        assert torch.equal(out, fuse_mertens(x, m, **kw))
        assert torch.equal(mertens_weights(z, m, **{k: v for k, v in kw.items() if k not in ("levels", "clip")}),
                           mertens_weights(x, m, **{k: v for k, v in kw.items() if k not in ("levels", "clip")}))
    # and the z / 255 frames of the default float convention differ from OpenCV's levels by float32 rounding only
    if kw is OPENCV:
        assert float((fuse_mertens(z / 255.0, **kw) - fuse_mertens(z, **kw)).abs().max()) <= 1e-6


@pytest.mark.parametrize("kw", [{}, OPENCV], ids=["paper", "opencv"])
@pytest.mark.parametrize("h,w", [(40, 50), (200, 330)], ids=["small", "one-pass"])
def test_masked_values_are_never_read(kw, h, w, device):
    """Masked pixels are replaced by the mean of the frames valid there before anything reads them: the fused
    image and the weights are bit-identical whatever the masked pixels hold (a warp's black border or noise),
    for pixel and per-channel masks and uint8 codes; the input is not modified."""
    g = torch.Generator().manual_seed(h + 3 * w)
    z = torch.randint(0, 256, (2, 3, 3, h, w), generator=g, dtype=torch.uint8)
    mask = torch.ones(2, 3, 1, h, w, dtype=torch.bool)
    mask[:, 0, :, :, : w // 5] = False  # a shifted-in border
    mask[:, 2, :, h // 2 :, :] &= torch.rand(2, 1, h - h // 2, w, generator=g) > 0.3  # scattered holes
    per_channel = mask.expand(2, 3, 3, h, w).clone()
    per_channel[:, 1, 1, :5, :5] = False  # one channel invalid: the whole pixel is
    wkw = {k: v for k, v in kw.items() if k not in ("levels", "clip")}
    for m in (mask, per_channel):
        m_px = (m.all(dim=2, keepdim=True) if m.shape[2] > 1 else m).to(device)
        m = m.to(device)
        for frames in (z.to(device), (z.float() / 255.0).to(device)):
            other = torch.where(m_px, frames, torch.zeros_like(frames))  # black where masked
            noisy = torch.where(m_px, frames, torch.full_like(frames, 255 if frames.dtype == torch.uint8 else 1))
            before = frames.clone()
            out = fuse_mertens(frames, m, **kw)
            assert torch.equal(frames, before)
            assert torch.equal(fuse_mertens(other, m, **kw), out) and torch.equal(fuse_mertens(noisy, m, **kw), out)
            wm = mertens_weights(frames, m, **wkw)
            assert torch.equal(mertens_weights(other, m, **wkw), wm)
            assert bool((wm[~m_px] == 0).all())


def test_one_pass_path_rejects_bad_values_anywhere(monkeypatch):
    """On the one-pass path too (many chunks), a NaN, an Inf, a value above 1 or below 0 anywhere (first row, last
    row of the last frame, middle), even one ulp above 1 or a negative subnormal, raises a typed error naming the
    problem; -0.0 passes (it is in [0, 1]); with value checks off nothing is scanned."""
    from torchhdr.core.checks import value_checks
    from torchhdr.fusion import mertens as mod

    monkeypatch.setattr(mod, "_CHUNK_PIXELS", 3000)  # many chunks
    x = torch.rand(2, 3, 3, 130, 90, generator=torch.Generator().manual_seed(4))
    above = float(torch.nextafter(torch.tensor(1.0), torch.tensor(2.0)))
    cases = ((float("nan"), "finite"), (float("inf"), "finite"), (-float("inf"), "finite"), (1.5, "<= 1"),
             (above, "<= 1"), (-0.25, ">= 0"), (-1e-45, ">= 0"))
    for kw in (OPENCV, {}):
        for bad, match in cases:
            for where in ((1, 2, 0, 129, 89), (0, 0, 2, 0, 0), (1, 1, 1, 64, 45)):
                y = x.clone()
                y[where] = bad
                with pytest.raises(ValueRangeError, match=match):
                    fuse_mertens(y, **kw)
        y = x.clone()
        y[0, 1, 0, 5, 5] = -0.0
        assert torch.isfinite(fuse_mertens(y, **kw)).all() and torch.equal(y[0, 1, 0, 5, 5], torch.tensor(-0.0))
        assert torch.equal(fuse_mertens(y, **kw), fuse_mertens(x.where(y != 0, 0.0), **kw))
    y = x.clone()
    y[1, 1, 1, 64, 45] = 1.5
    with value_checks(False):
        assert torch.isfinite(fuse_mertens(y, **OPENCV)).all()


# ---------------------------------------------------------------------------------------------- OpenCV parity


def _scenes() -> list[pathlib.Path]:
    fusion = sorted(p for p in (DATA / "fusion").glob("*") if p.is_dir()) if (DATA / "fusion").is_dir() else []
    return fusion + [DATA / "stacks" / "memorial"]


@pytest.mark.parametrize("codes", [False, True], ids=["float", "uint8"])
@pytest.mark.parametrize("scene", _scenes(), ids=lambda p: p.name)
def test_opencv_preset_matches_cv2_merge_mertens_on_real_data(scene, codes, device):
    """Full-size frames (1080x720 JPEG x 3; memorial 512x768 PNG x 16), as float32 z / 255 or as the uint8
    codes cv2 is given: within OpenCV's own test tolerance 3/255. Measured max |difference|: ~2e-4/255 on every
    scene (the weights replay OpenCV's float32 order)."""
    cv2 = pytest.importorskip("cv2")
    if not scene.is_dir():
        pytest.skip(f"real test data missing: {scene}")
    files = sorted(p for p in scene.iterdir() if p.suffix.lower() in (".jpg", ".png"))
    bgr = [cv2.imread(str(f)) for f in files]
    ref = cv2.createMergeMertens().process(bgr)  # float32 BGR (H, W, 3)
    x = torch.from_numpy(np.stack([b[..., ::-1] for b in bgr]).copy()).permute(0, 3, 1, 2)[None]
    x = x.to(device) if codes else x.to(device, torch.float32) / 255.0
    with torch.inference_mode():
        out = FuseMertens(**OPENCV)(x)
    ours = out[0].permute(1, 2, 0).cpu().numpy()[..., ::-1]
    err = float(np.abs(ours - ref).max()) * 255
    assert err <= 3.0, f"{scene.name}: max |ours - cv2| = {err:.3f}/255"
    if device.type == "cpu":
        assert err <= 0.01, f"{scene.name}: {err:.4f}/255 (same float32 operation order as cv2 expected)"
    assert not math.isnan(err)


def test_fast_paths_run_with_the_off_cpu_scalar_helpers(monkeypatch):
    """Off the CPU ``_sc`` hands ops plain Python numbers and ``_sc_t`` fresh 0-dim tensors; with both patched to
    that behaviour the no-autograd paths (float and uint8 frames, masks) still run on CPU and give the same result
    (an op that needs a tensor argument would raise here; this stands in for the CUDA run)."""
    from torchhdr.fusion import mertens as mod
    from torchhdr.fusion import pyramids as pyr

    g = torch.Generator().manual_seed(4)
    x = (torch.rand(1, 3, 3, 70, 90, generator=g) * 255).round() / 255
    m = torch.rand(1, 3, 1, 70, 90, generator=g) > 0.1
    cases = [(x, None, {}), (x, m, OPENCV), ((x * 255).round().to(torch.uint8), None, OPENCV)]
    want = [fuse_mertens(xx, mm, **kw) for xx, mm, kw in cases]
    wts = mertens_weights(x, m)
    monkeypatch.setattr(pyr, "_sc", lambda value, like, dtype=None: value)
    monkeypatch.setattr(mod, "_sc", lambda value, like, dtype=None: value)
    monkeypatch.setattr(pyr, "_sc_t", lambda value, like: torch.full((), value, dtype=like.dtype))
    for (xx, mm, kw), ref in zip(cases, want):
        torch.testing.assert_close(fuse_mertens(xx, mm, **kw), ref, rtol=0, atol=1e-6)
    torch.testing.assert_close(mertens_weights(x, m), wts, rtol=0, atol=1e-7)
