"""fusion.pyramids: OpenCV-compatible pyrDown / pyrUp, exact Laplacian reconstruction, frame-by-frame blending."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchhdr.core.errors import ConfigError, DeviceError, DTypeError, ShapeError
from torchhdr.fusion import (
    default_levels,
    gaussian_pyramid,
    laplacian_blend,
    laplacian_collapse,
    laplacian_pyramid,
    pyr_down,
    pyr_up,
)

SIZES = [(97, 61), (64, 64), (5, 3), (2, 7), (1, 4), (3, 1)]


def _hwc(x: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(x[0].permute(1, 2, 0).double().cpu().numpy().astype(np.float32))


@pytest.mark.parametrize("h,w", SIZES)
def test_pyr_down_and_up_match_opencv(h, w):
    cv2 = pytest.importorskip("cv2")
    x = torch.rand(1, 3, h, w, generator=torch.Generator().manual_seed(h * 100 + w))
    if h > 1 and w > 1:  # cv2.pyrDown refuses a side of 1
        d = pyr_down(x)
        assert d.shape == (1, 3, (h + 1) // 2, (w + 1) // 2)
        np.testing.assert_allclose(_hwc(d), cv2.pyrDown(_hwc(x)), atol=1e-6)
    for th, tw in {(2 * h - 1, 2 * w - 1), (2 * h, 2 * w), (2 * h - 1, 2 * w)}:
        if th < 1 or tw < 1:
            continue
        u = pyr_up(x, (th, tw))
        ref = cv2.pyrUp(_hwc(x), dstsize=(tw, th))
        np.testing.assert_allclose(_hwc(u), ref.reshape(th, tw, -1), atol=1e-6)


@pytest.mark.parametrize("h,w", [(97, 61), (33, 128), (1, 9), (16, 16)])
def test_laplacian_collapse_reconstructs_input(h, w, device, dtype):
    x = torch.rand(2, 3, h, w, generator=torch.Generator().manual_seed(1), dtype=torch.float64).to(device, dtype)
    pyr = laplacian_pyramid(x)
    assert len(pyr) == default_levels(h, w)
    sizes = [tuple(p.shape[-2:]) for p in pyr]
    assert sizes == [tuple(g.shape[-2:]) for g in gaussian_pyramid(x)]
    assert all(p.dtype == dtype and p.device.type == device.type for p in pyr)
    rec = laplacian_collapse(pyr)
    tol = 1e-6 if dtype == torch.float32 else 1e-12
    assert rec.shape == x.shape and float((rec - x).abs().max()) <= tol
    # the coarsest level is the Gaussian residual
    assert torch.allclose(pyr[-1], gaussian_pyramid(x)[-1])


def test_pyramid_sizes_follow_opencv():
    x = torch.zeros(1, 1, 13, 8)
    assert [tuple(g.shape[-2:]) for g in gaussian_pyramid(x, levels=5)] == [(13, 8), (7, 4), (4, 2), (2, 1), (1, 1)]
    assert default_levels(768, 1024) == 10 and default_levels(512, 768) == 10 and default_levels(3000, 4000) == 12


def test_blend_with_constant_weights_is_the_weighted_average_of_the_frames(device, dtype):
    g = torch.Generator().manual_seed(2)
    x = torch.rand(2, 3, 3, 40, 27, generator=g, dtype=torch.float64).to(device, dtype)
    w = torch.tensor([0.2, 0.3, 0.5], dtype=dtype, device=device).view(1, 3, 1, 1, 1).expand(2, 3, 1, 40, 27)
    out = laplacian_blend(x, w)
    ref = (x * w).sum(dim=1)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    assert out.dtype == dtype and float((out - ref).abs().max()) <= tol


def test_blend_equals_blend_of_explicit_pyramids(device):
    """The frame-by-frame accumulation equals the textbook form sum_n L_l(x_n) G_l(w_n), collapsed."""
    g = torch.Generator().manual_seed(3)
    x = torch.rand(1, 4, 3, 70, 45, generator=g, dtype=torch.float64).to(device)
    w = torch.rand(1, 4, 1, 70, 45, generator=g, dtype=torch.float64).to(device)
    w = w / w.sum(dim=1, keepdim=True)
    levels = 5
    lap = [laplacian_pyramid(x[:, k], levels=levels) for k in range(4)]
    gau = [gaussian_pyramid(w[:, k], levels=levels) for k in range(4)]
    ref = laplacian_collapse([sum(lap[k][lv] * gau[k][lv] for k in range(4)) for lv in range(levels)])
    out = laplacian_blend(x, w, levels=levels)
    assert float((out - ref).abs().max()) < 1e-12
    # per-channel weights are accepted too
    out_c = laplacian_blend(x, w.expand(1, 4, 3, 70, 45), levels=levels)
    assert torch.allclose(out_c, out, atol=1e-12)


def test_small_level_matrices_are_the_stencils(device):
    """The small levels are blended with separable pyr_down / pyr_up matrices: for every size up to 64 (odd, even,
    1), ``Dy @ x @ Dx`` is pyr_down(x) and ``Uy @ y @ Ux`` is pyr_up(y, size), borders included."""
    from torchhdr.fusion import pyramids as pyr

    g = torch.Generator().manual_seed(5)
    for h in (1, 2, 3, 4, 5, 8, 13, 48, 64):
        for w in (1, 2, 3, 7, 16, 33, 64):
            x = torch.rand(2, 3, h, w, generator=g, dtype=torch.float64).to(device)
            y = torch.rand(2, 3, (h + 1) // 2, (w + 1) // 2, generator=g, dtype=torch.float64).to(device)
            dy, dx, uy, ux = pyr._level_matrices(h, w, torch.float64, x.device)
            assert float((dy @ x @ dx - pyr_down(x)).abs().max()) < 1e-15
            assert float((uy @ y @ ux - pyr_up(y, (h, w))).abs().max()) < 1e-15


@pytest.mark.parametrize("chunk,batch_pixels", [(1, 4096), (200, 16), (5000, 4096), (1 << 17, 1)])
@pytest.mark.parametrize("h,w", [(133, 70), (61, 97)])
def test_chunked_fast_path_equals_the_autograd_path(monkeypatch, chunk, batch_pixels, h, w):
    """The no-grad path works coarse to fine on chunks of rows (reused buffers, recursion down to levels of at most
    ``_BATCH_PIXELS`` pixels); any chunk size, depth and odd or even size gives the autograd path's result."""
    from torchhdr.fusion import pyramids as pyr

    monkeypatch.setattr(pyr, "_CHUNK_ELEMS", chunk)
    monkeypatch.setattr(pyr, "_BATCH_PIXELS", batch_pixels)
    g = torch.Generator().manual_seed(9)
    x = torch.rand(2, 3, 3, h, w, generator=g, dtype=torch.float64)
    wt = torch.rand(2, 3, 1, h, w, generator=g, dtype=torch.float64)
    fast = laplacian_blend(x, wt)
    slow = laplacian_blend(x.clone().requires_grad_(True), wt).detach()
    assert float((fast - slow).abs().max()) < 1e-12
    wc = torch.rand(2, 3, 3, h, w, generator=g, dtype=torch.float64)  # per-channel weights
    fast_c = laplacian_blend(x, wc, levels=4)
    slow_c = laplacian_blend(x.clone().requires_grad_(True), wc, levels=4).detach()
    assert float((fast_c - slow_c).abs().max()) < 1e-12
    x0 = x[:, 0]
    d = pyr._down(x0, pyr._Workspace(x0.device, x0.dtype), "t")
    assert float((pyr_down(x0) - d).abs().max()) < 1e-12


def test_blend_batched_equals_per_stack():
    g = torch.Generator().manual_seed(4)
    x = torch.rand(3, 2, 3, 33, 20, generator=g)
    w = torch.rand(3, 2, 1, 33, 20, generator=g)
    out = laplacian_blend(x, w)
    for b in range(3):
        assert torch.allclose(out[b : b + 1], laplacian_blend(x[b : b + 1], w[b : b + 1]), atol=1e-6)


def test_pyramid_functions_are_differentiable():
    x = torch.rand(1, 1, 9, 7, dtype=torch.float64, requires_grad=True)
    w = torch.rand(1, 2, 1, 9, 7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: laplacian_collapse(laplacian_pyramid(t, levels=3)), (x,))
    xs = torch.rand(1, 2, 1, 9, 7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: laplacian_blend(a, b, levels=3), (xs, w))


def test_bad_inputs_raise_typed_errors():
    x = torch.rand(1, 3, 8, 8)
    with pytest.raises(DTypeError, match="floating-point"):
        pyr_down(torch.zeros(1, 3, 8, 8, dtype=torch.uint8))
    with pytest.raises(ShapeError, match=r"4-D"):
        pyr_down(torch.rand(3, 8, 8))
    with pytest.raises(ShapeError, match="2H or 2H-1"):
        pyr_up(x, (20, 16))
    with pytest.raises(ConfigError, match="levels"):
        gaussian_pyramid(x, levels=0)
    with pytest.raises(ShapeError, match="follow"):
        laplacian_collapse([x, torch.rand(1, 3, 5, 4)])
    with pytest.raises(ShapeError, match="weights"):
        laplacian_blend(torch.rand(1, 2, 3, 8, 8), torch.rand(1, 3, 1, 8, 8))
    if torch.cuda.is_available():
        with pytest.raises(DeviceError):
            laplacian_blend(torch.rand(1, 2, 3, 8, 8), torch.rand(1, 2, 1, 8, 8, device="cuda"))


def test_inputs_not_modified():
    x = torch.rand(1, 2, 3, 17, 12)
    w = torch.rand(1, 2, 1, 17, 12)
    x0, w0 = x.clone(), w.clone()
    laplacian_blend(x, w)
    laplacian_pyramid(x[:, 0])
    assert torch.equal(x, x0) and torch.equal(w, w0)
