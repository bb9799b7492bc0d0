"""patchmatch.search: PatchMatch nearest-neighbour fields (Barnes et al. 2009)."""

from __future__ import annotations

import pytest
import torch

from torchhdr.core.errors import (
    ConfigError,
    DeviceError,
    DTypeError,
    ShapeError,
    ValueRangeError,
)
from torchhdr.patchmatch import (
    PatchMatchSearch,
    patch_cost,
    patchmatch_search,
    pca_patch_basis,
    upsample_nnf,
)

from ._texture import naive_cost, rotated, texture


def gen(seed: int = 7) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def translated_pair(dx: int, dy: int, n: int = 40, seed: int = 0, **kw):
    """source = crop of a bigger texture, target(p) = source(p + (dx, dy)) where that is inside."""
    m = 8
    big = texture(n + 2 * m, n + 2 * m, seed, **kw)
    src = big[:, :, m : m + n, m : m + n]
    tgt = big[:, :, m + dy : m + dy + n, m + dx : m + dx + n]
    return tgt.contiguous(), src.contiguous()


def true_valid(n: int, dx: int, dy: int, r: int) -> torch.Tensor:
    """Target pixels whose true source patch lies inside the source."""
    x = torch.arange(n)
    vx = (x + dx >= r) & (x + dx <= n - 1 - r)
    vy = (x + dy >= r) & (x + dy <= n - 1 - r)
    return vy[:, None] & vx[None, :]


def test_translation_found(device, dtype):
    dx, dy, n, p = 5, -3, 40, 5
    tgt, src = translated_pair(dx, dy, n, dtype=dtype, device=device)
    off, cost = patchmatch_search(tgt, src, patch_size=p, iterations=5, generator=gen())
    assert off.shape == (1, 2, n, n) and off.dtype == torch.long and off.device == tgt.device
    assert cost.shape == (1, 1, n, n) and cost.dtype == dtype
    ok = (off[0, 0] == dx) & (off[0, 1] == dy)
    v = true_valid(n, dx, dy, p // 2).to(device)
    assert ok[v].double().mean() >= 0.99
    # exact matches of a pure translation cost 0 where the whole target patch is inside the target
    inner = torch.zeros_like(v)
    inner[2:-2, 2:-2] = True
    tol = 1e-10 if dtype == torch.float64 else 1e-5
    assert float(cost[0, 0][v & inner & ok].abs().max()) <= tol


def test_rotation_found():
    n, p = 64, 5
    src = texture(n, n, 3)
    tgt, ox, oy = rotated(src, 10.0)
    off, cost = patchmatch_search(tgt, src, patch_size=p, iterations=5, generator=gen())
    r = p // 2
    sx, sy = ox + torch.arange(n), oy + torch.arange(n)[:, None]
    v = (sx.round() >= r) & (sx.round() <= n - 1 - r) & (sy.round() >= r) & (sy.round() <= n - 1 - r)
    # one of the two integer neighbours of the exact sub-pixel match on each axis
    within = ((off[0, 0] - ox).abs() < 1) & ((off[0, 1] - oy).abs() < 1)
    assert within[v].double().mean() >= 0.95
    # the search is at least as good as the rounded ground truth
    truth = torch.stack([ox.round(), oy.round()]).long()[None]
    c_true = patch_cost(tgt, src, truth, patch_size=p)
    assert (cost <= c_true + 1e-6)[0, 0][v].double().mean() >= 0.98


def test_cost_is_exact_patch_ssd_and_weights():
    tgt, src = texture(9, 10, 1), texture(11, 12, 2)
    w = torch.rand(1, 1, 9, 10, generator=gen(3))
    off, cost = patchmatch_search(tgt, src, None, None, w, patch_size=3, iterations=2, generator=gen())
    torch.testing.assert_close(cost[0, 0].double(), naive_cost(tgt, src, off, 3, w), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(patch_cost(tgt, src, off, weights=w, patch_size=3), cost)


def test_patch_cost_matches_naive_for_any_offsets():
    tgt, src = texture(7, 8, 1, c=2), texture(6, 9, 2, c=2)
    off = torch.randint(-6, 7, (1, 2, 7, 8), generator=gen())
    torch.testing.assert_close(patch_cost(tgt, src, off, patch_size=3)[0, 0].double(), naive_cost(tgt, src, off, 3),
                               rtol=1e-5, atol=1e-6)


def test_exhaustive_optimum_on_tiny_images():
    """Random search covers the source: with many iterations even an incoherent pair reaches the brute-force optimum."""
    tgt, src = texture(8, 8, 4), texture(10, 10, 5)
    _off, cost = patchmatch_search(tgt, src, patch_size=3, iterations=40, generator=gen())
    best = torch.full((8, 8), float("inf"), dtype=torch.float64)
    for cy in range(1, 9):
        for cx in range(1, 9):
            o = torch.stack([cx - torch.arange(8).expand(8, 8), cy - torch.arange(8)[:, None].expand(8, 8)])[None]
            best = torch.minimum(best, patch_cost(tgt, src, o, patch_size=3)[0, 0].double())
    assert bool((cost[0, 0].double() >= best - 1e-6).all())  # nothing beats the optimum (cost is exact)
    at_opt = (cost[0, 0].double() - best).abs() <= 1e-6
    assert at_opt.double().mean() >= 0.95  # 64 candidates, about 80 uniform draws each: a few may miss


def test_deterministic_under_generator():
    tgt, src = translated_pair(2, 1, 24)
    a = patchmatch_search(tgt, src, patch_size=3, iterations=2, generator=gen(5))
    b = patchmatch_search(tgt, src, patch_size=3, iterations=2, generator=gen(5))
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    c = patchmatch_search(tgt, src, patch_size=3, iterations=0, generator=gen(6))
    d = patchmatch_search(tgt, src, patch_size=3, iterations=0, generator=gen(5))
    assert not torch.equal(c[0], d[0])
    # no generator: a fixed seed, reproducible
    e, f = patchmatch_search(tgt, src, iterations=1), patchmatch_search(tgt, src, iterations=1)
    assert torch.equal(e[0], f[0])


def test_multi_source_index():
    n, p = 32, 5
    a, b = texture(n, n, 10), texture(n, n, 11)
    tgt = torch.cat([a[..., : n // 2], b[..., n // 2 :]], dim=-1)
    sources = torch.stack([a, b], dim=1)  # (1, 2, C, H, W)
    off, cost, idx = patchmatch_search(tgt, sources, patch_size=p, iterations=5, generator=gen())
    assert idx.shape == (1, 1, n, n) and idx.dtype == torch.long
    r = p // 2
    left, right = idx[0, 0, r:-r, r : n // 2 - r], idx[0, 0, r:-r, n // 2 + r : -r]
    assert (left == 0).double().mean() >= 0.98 and (right == 1).double().mean() >= 0.98
    zero = (off[0, :, r:-r, r:-r] == 0).all(0)
    assert zero.double().mean() >= 0.95
    # cost and voting read the indexed source
    torch.testing.assert_close(patch_cost(tgt, sources, off, idx, patch_size=p), cost)


def test_source_mask_never_matched():
    n, p = 32, 5
    tgt, src = translated_pair(0, 0, n, seed=3)
    mask = torch.ones(1, 1, n, n, dtype=torch.bool)
    mask[..., 10:20, 12:22] = False  # the target's own content there is forbidden
    off, cost = patchmatch_search(tgt, src, None, None, None, mask, patch_size=p, iterations=4, generator=gen())
    r = p // 2
    cx = torch.arange(n) + off[0, 0]
    cy = torch.arange(n)[:, None] + off[0, 1]
    # no matched source patch touches a masked pixel
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            assert bool(mask[0, 0][cy + dy, cx + dx].all())
    assert torch.isfinite(cost).all()
    # away from the masked region the identity is still found
    far = torch.ones(n, n, dtype=torch.bool)
    far[10 - 2 * r : 20 + 2 * r, 12 - 2 * r : 22 + 2 * r] = False
    far[:r], far[-r:], far[:, :r], far[:, -r:] = False, False, False, False
    assert (off[0][:, far] == 0).all(0).double().mean() >= 0.98


def test_masked_source_of_a_stack_never_matched():
    n = 24
    big = texture(n + 8, n + 8, 5)
    stack = torch.stack([big[..., :n, :n], big[..., 8:, 8:]], 1)
    tgt = big[..., 2 : n + 2, 3 : n + 3]
    mask = torch.ones(1, 2, 1, n, n, dtype=torch.bool)
    mask[:, 0] = False  # source 0 is unusable, although it holds most of the target
    _off, cost, idx = patchmatch_search(tgt, stack, None, None, None, mask, patch_size=3, iterations=2, generator=gen())
    assert bool((idx == 1).all()) and bool(torch.isfinite(cost).all())


def test_window_limit_respected():
    n, p, win = 32, 3, 2
    tgt, src = translated_pair(6, 0, n)  # true shift outside the window
    off, _ = patchmatch_search(tgt, src, patch_size=p, iterations=3, window=win, generator=gen())
    assert int(off.abs().max()) <= win
    off2, _ = patchmatch_search(tgt, src, patch_size=p, iterations=4, window=7, generator=gen())
    assert int(off2.abs().max()) <= 7
    v = true_valid(n, 6, 0, p // 2)
    assert ((off2[0, 0] == 6) & (off2[0, 1] == 0))[v].double().mean() >= 0.98


def test_window_with_target_larger_than_source():
    src, tgt = texture(12, 12, 1), texture(30, 30, 2)
    off, cost = patchmatch_search(tgt, src, patch_size=3, iterations=2, window=3, generator=gen())
    cx, cy = torch.arange(30) + off[0, 0], torch.arange(30)[:, None] + off[0, 1]
    inside = (cx >= 1) & (cx <= 10) & (cy >= 1) & (cy <= 10)
    assert bool(inside.all())  # centres always inside the source
    reach = (torch.arange(30) <= 13)[None, :] & (torch.arange(30) <= 13)[:, None]  # the window meets the source
    assert bool(torch.isfinite(cost[0, 0][reach]).all()) and bool(torch.isinf(cost[0, 0][~reach]).all())
    assert int(off[0][:, reach].abs().max()) <= 3


def test_init_and_upsampled_init():
    dx, dy, n = 4, 2, 32
    tgt, src = translated_pair(dx, dy, n)
    truth = torch.tensor([dx, dy]).view(1, 2, 1, 1).expand(1, 2, n, n).contiguous()
    off, _cost = patchmatch_search(tgt, src, truth, patch_size=3, iterations=0)
    v = true_valid(n, dx, dy, 1)
    assert (off[0][:, v] == torch.tensor([dx, dy]).view(2, 1)).all()
    # a half-size NNF with half the offsets, upsampled
    coarse = torch.tensor([dx // 2, dy // 2]).view(1, 2, 1, 1).expand(1, 2, n // 2, n // 2).contiguous()
    up, _ = upsample_nnf(coarse, size=(n, n))
    assert torch.equal(up, truth)
    off2, _ = patchmatch_search(tgt, src, coarse, patch_size=3, iterations=0)
    assert torch.equal(off2, off)


def test_projection_mode():
    dx, dy, n, p = 3, 2, 40, 5
    tgt, src = translated_pair(dx, dy, n)
    off, cost = patchmatch_search(tgt, src, patch_size=p, iterations=5, projection=8, generator=gen())
    v = true_valid(n, dx, dy, p // 2)
    assert ((off[0, 0] == dx) & (off[0, 1] == dy))[v].double().mean() >= 0.95
    torch.testing.assert_close(cost, patch_cost(tgt, src, off, patch_size=p))  # returned cost is exact
    u = pca_patch_basis(tgt, src, patch_size=3, dims=27)
    torch.testing.assert_close(u @ u.T, torch.eye(27, dtype=u.dtype), atol=1e-8, rtol=0)


def test_batched_equals_per_item():
    n = 28
    t1, s1 = translated_pair(3, 1, n, seed=1)
    t2, s2 = translated_pair(-2, 4, n, seed=2)
    tgt, src = torch.cat([t1, t2]), torch.cat([s1, s2])
    off, cost = patchmatch_search(tgt, src, patch_size=3, iterations=5, generator=gen())
    for i, (dx, dy) in enumerate([(3, 1), (-2, 4)]):
        v = true_valid(n, dx, dy, 1)
        assert ((off[i, 0] == dx) & (off[i, 1] == dy))[v].double().mean() >= 0.98
        # the batched cost of item i is that item's own patch cost
        torch.testing.assert_close(cost[i : i + 1], patch_cost(tgt[i : i + 1], src[i : i + 1], off[i : i + 1], patch_size=3))
    # a given NNF (no randomness): batched == per item exactly
    o0, c0 = patchmatch_search(tgt, src, off, patch_size=3, iterations=0)
    for i in range(2):
        oi, ci = patchmatch_search(tgt[i : i + 1], src[i : i + 1], off[i : i + 1], patch_size=3, iterations=0)
        assert torch.equal(o0[i : i + 1], oi) and torch.equal(c0[i : i + 1], ci)


def test_empty_batch_and_inputs_unchanged():
    tgt, src = texture(12, 12, 1), texture(12, 12, 2)
    t0, s0 = tgt.clone(), src.clone()
    patchmatch_search(tgt, src, patch_size=3, iterations=1)
    assert torch.equal(tgt, t0) and torch.equal(src, s0)
    off, cost = patchmatch_search(tgt[:0], src[:0], patch_size=3)
    assert off.shape == (0, 2, 12, 12) and cost.shape == (0, 1, 12, 12)


def test_module_equals_function():
    tgt, src = texture(16, 16, 1), texture(16, 16, 2)
    stack = torch.stack([src, tgt], 1)
    op = PatchMatchSearch(patch_size=3, iterations=2)
    assert op.get_config()["patch_size"] == 3 and "iterations=2" in op.extra_repr()
    a = op(tgt, stack)
    b = patchmatch_search(tgt, stack, patch_size=3, iterations=2)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    _off, _cost, idx = op(tgt, src)  # 4-D source: index 0
    assert torch.equal(idx, torch.zeros_like(idx))


def test_bad_inputs():
    tgt, src = texture(12, 12, 1), texture(12, 12, 2)
    with pytest.raises(DTypeError, match="floating-point"):
        patchmatch_search((tgt * 255).to(torch.uint8), src)
    with pytest.raises(ShapeError, match=r"\(B, C, H, W\)"):
        patchmatch_search(tgt[0], src)
    with pytest.raises(ShapeError, match="channels"):
        patchmatch_search(tgt, src[:, :2])
    with pytest.raises(ShapeError, match="patch_size"):
        patchmatch_search(tgt, src[..., :4, :4], patch_size=5)
    with pytest.raises(ConfigError, match="odd"):
        patchmatch_search(tgt, src, patch_size=4)
    with pytest.raises(ConfigError, match="window"):
        patchmatch_search(tgt, src, window=-1)
    with pytest.raises(ConfigError, match="iterations"):
        PatchMatchSearch(iterations=1.5)
    with pytest.raises(ConfigError, match="generator"):
        patchmatch_search(tgt, src, generator=3)
    with pytest.raises(DTypeError, match="bool"):
        patchmatch_search(tgt, src, source_mask=torch.ones(1, 1, 12, 12))
    with pytest.raises(ShapeError, match="source_mask"):
        patchmatch_search(tgt, src, source_mask=torch.ones(1, 1, 11, 12, dtype=torch.bool))
    with pytest.raises(DTypeError, match="init"):
        patchmatch_search(tgt, src, torch.zeros(1, 2, 12, 12))
    with pytest.raises(ShapeError, match="init"):
        patchmatch_search(tgt, src, torch.zeros(1, 3, 12, 12, dtype=torch.long))
    with pytest.raises(ShapeError, match="weights"):
        patchmatch_search(tgt, src, weights=torch.ones(1, 1, 12, 11))
    with pytest.raises(ValueRangeError, match="weights"):
        patchmatch_search(tgt, src, weights=-torch.ones(1, 1, 12, 12))
    bad = tgt.clone()
    bad[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueRangeError, match="finite"):
        patchmatch_search(bad, src)
    if torch.cuda.is_available():
        with pytest.raises(DeviceError):
            patchmatch_search(tgt, src.cuda())
