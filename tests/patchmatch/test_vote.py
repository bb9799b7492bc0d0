"""patchmatch.vote: coherence, completeness and bidirectional voting; bds_energy."""

from __future__ import annotations

import pytest
import torch

from torchhdr.core.errors import ConfigError, DTypeError, ShapeError, ValueRangeError
from torchhdr.patchmatch import (
    PatchMatchVote,
    bds_energy,
    patch_cost,
    patchmatch_search,
    patchmatch_vote,
    patchmatch_vote_completeness,
    vote_bds,
)

from ._texture import naive_cost, texture


def zeros_nnf(b: int, h: int, w: int, device="cpu") -> torch.Tensor:
    return torch.zeros(b, 2, h, w, dtype=torch.long, device=device)


def const_nnf(dx: int, dy: int, h: int, w: int) -> torch.Tensor:
    return torch.tensor([dx, dy]).view(1, 2, 1, 1).expand(1, 2, h, w).contiguous()


def naive_coherence(src: torch.Tensor, off: torch.Tensor, p: int, weights=None) -> torch.Tensor:
    """Reference by loops: q gets S(q + off(p)) from every patch p containing q (inside the source)."""
    r = p // 2
    _, c, hs, ws = src.shape
    h, w = off.shape[-2:]
    num = torch.zeros(c, h, w, dtype=torch.float64)
    den = torch.zeros(h, w, dtype=torch.float64)
    for y in range(h):
        for x in range(w):
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    qx, qy = x + dx, y + dy
                    sx, sy = qx + int(off[0, 0, y, x]), qy + int(off[0, 1, y, x])
                    if 0 <= qx < w and 0 <= qy < h and 0 <= sx < ws and 0 <= sy < hs:
                        wp = 1.0 if weights is None else float(weights[0, 0, y, x])
                        num[:, qy, qx] += wp * src[0, :, sy, sx].double()
                        den[qy, qx] += wp
    return torch.where(den > 0, num / den.clamp(min=1e-300), torch.zeros_like(num))[None]


def test_identity_nnf_returns_source(device, dtype):
    src = texture(13, 11, 1, b=2, dtype=dtype, device=device)
    out = patchmatch_vote(src, zeros_nnf(2, 13, 11, device))
    assert out.dtype == dtype and out.device == src.device
    if dtype == torch.float32:
        assert torch.equal(out, src)  # float64 accumulation: exact
    torch.testing.assert_close(out, src, rtol=0, atol=4 * torch.finfo(dtype).eps)
    # stacks: the index picks the source
    stack = torch.stack([src, 1 - src], 1)
    idx = torch.ones(2, 1, 13, 11, dtype=torch.long, device=device)
    torch.testing.assert_close(patchmatch_vote(stack, zeros_nnf(2, 13, 11, device), idx), 1 - src, rtol=0,
                               atol=4 * torch.finfo(dtype).eps)
    torch.testing.assert_close(patchmatch_vote_completeness(src, zeros_nnf(2, 13, 11, device), size=(13, 11)), src,
                               rtol=0, atol=4 * torch.finfo(dtype).eps)
    z = zeros_nnf(2, 13, 11, device)
    torch.testing.assert_close(vote_bds(src, z, z), src, rtol=0, atol=4 * torch.finfo(dtype).eps)


def test_coherence_matches_naive_reference():
    src = texture(9, 10, 2)
    off = torch.randint(-4, 5, (1, 2, 7, 8), generator=torch.Generator().manual_seed(0))
    w = torch.rand(1, 1, 7, 8, generator=torch.Generator().manual_seed(1))
    for p, wt in [(3, None), (5, w)]:
        out = patchmatch_vote(src, off, weights=wt, patch_size=p)
        torch.testing.assert_close(out.double(), naive_coherence(src, off, p, wt), rtol=1e-5, atol=1e-6)


def test_translation_nnf_reconstructs_translated_target():
    big = texture(30, 30, 3)
    src, tgt = big[..., 2:26, 2:26], big[..., 5:29, 1:25]  # tgt(p) = src(p + (-1, 3))
    out = patchmatch_vote(src, const_nnf(-1, 3, 24, 24), patch_size=5)
    torch.testing.assert_close(out[..., :-3, 1:], tgt[..., :-3, 1:])  # where p + offset is inside the source


def test_search_then_vote_reproduces_target():
    big = texture(40, 40, 4)
    src, tgt = big[..., 4:36, 4:36].contiguous(), big[..., 6:38, 1:33].contiguous()
    off, _cost = patchmatch_search(tgt, src, patch_size=5, iterations=4, generator=torch.Generator().manual_seed(0))
    out = patchmatch_vote(src, off, patch_size=5)
    inner = (slice(None), slice(None), slice(4, -6), slice(7, -4))
    torch.testing.assert_close(out[inner], tgt[inner], rtol=0, atol=1e-5)


def test_weights_zero_patches_do_not_vote():
    src = texture(10, 10, 5)
    w = torch.ones(1, 1, 10, 10)
    w[..., 3:8, 3:8] = 0  # with p = 3 the pixel (5, 5) is covered only by zero-weight patches
    out = patchmatch_vote(src, zeros_nnf(1, 10, 10), weights=w, patch_size=3)
    assert float(out[..., 5, 5].abs().max()) == 0.0
    torch.testing.assert_close(out[..., 0, 0], src[..., 0, 0])


def test_completeness_splats_through_reverse_nnf():
    p, h, w = 3, 12, 12
    src = texture(8, 8, 6)
    # every source patch lands at s + (2, 3)
    out = patchmatch_vote_completeness(src, const_nnf(2, 3, 8, 8), size=(h, w), patch_size=p)
    torch.testing.assert_close(out[..., 3:11, 2:10], src)
    assert float(out[..., :3, :].abs().max()) == 0.0 and float(out[..., :, :2].abs().max()) == 0.0
    # stacks: each source with its own reverse field; both land on the same place -> their mean
    stack = torch.stack([src, 1 - src], 1)
    rev = torch.stack([const_nnf(2, 3, 8, 8), const_nnf(2, 3, 8, 8)], 1)
    torch.testing.assert_close(patchmatch_vote_completeness(stack, rev, size=(h, w), patch_size=p)[..., 3:11, 2:10],
                               torch.full_like(src, 0.5))


def test_bds_vote_weights():
    src = texture(10, 10, 7)
    z = zeros_nnf(1, 10, 10)
    coh = patchmatch_vote(src, const_nnf(1, 0, 10, 10), patch_size=3)
    comp = patchmatch_vote_completeness(src, z, size=(10, 10), patch_size=3)
    torch.testing.assert_close(vote_bds(src, const_nnf(1, 0, 10, 10), z, patch_size=3, coherence=1, completeness=0), coh)
    torch.testing.assert_close(vote_bds(src, const_nnf(1, 0, 10, 10), z, patch_size=3, coherence=0, completeness=1), comp)
    # same number of patches in both terms and full coverage in the interior: the blend is the weighted mean
    mix = vote_bds(src, const_nnf(1, 0, 10, 10), z, patch_size=3)
    torch.testing.assert_close(mix[..., 2:-2, 2:-3], (0.7 * coh + 0.3 * comp)[..., 2:-2, 2:-3])
    with pytest.raises(ConfigError, match="both 0"):
        vote_bds(src, z, z, coherence=0, completeness=0)


def test_bds_energy():
    x, y = texture(10, 10, 8), texture(12, 11, 9)
    z = zeros_nnf(1, 10, 10)
    assert bds_energy(x, x, z, z, patch_size=3).tolist() == [0.0]
    g = torch.Generator().manual_seed(0)
    t2s, c_t = patchmatch_search(x, y, patch_size=3, iterations=3, generator=g)
    s2t, c_s = patchmatch_search(y, x, patch_size=3, iterations=3, generator=g)
    e = bds_energy(x, y, t2s, s2t, patch_size=3)
    ref = naive_cost(y, x, s2t, 3).mean() + naive_cost(x, y, t2s, 3).mean()
    torch.testing.assert_close(e.double(), ref.view(1), rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(e, (c_s.mean() + c_t.mean()).view(1))
    # a worse NNF has a higher energy
    assert float(bds_energy(x, y, torch.zeros_like(t2s) + 1, s2t, patch_size=3)) > float(e)
    # stacks of sources: the completeness term averages over all their patches
    stack = torch.stack([y[..., :10, :10], x], 1)
    rev = torch.stack([zeros_nnf(1, 10, 10), z], 1)
    e2 = bds_energy(x, stack, z, rev, torch.ones(1, 1, 10, 10, dtype=torch.long), patch_size=3, coherence=0)
    torch.testing.assert_close(e2, patch_cost(y[..., :10, :10], x, z, patch_size=3).mean().view(1) / 2)


def test_module_equals_function_and_inputs_unchanged():
    src = texture(10, 10, 1)
    off = const_nnf(1, -1, 10, 10)
    s0 = src.clone()
    op = PatchMatchVote(patch_size=3)
    torch.testing.assert_close(op(src, off), patchmatch_vote(src, off, patch_size=3))
    assert torch.equal(src, s0)
    assert patchmatch_vote(src[:0], off[:0], patch_size=3).shape == (0, 3, 10, 10)


def test_bad_inputs():
    src = texture(10, 10, 1)
    z = zeros_nnf(1, 10, 10)
    with pytest.raises(DTypeError, match="long"):
        patchmatch_vote(src, z.float())
    with pytest.raises(ShapeError, match="offsets"):
        patchmatch_vote(src, z[:, :1])
    with pytest.raises(ShapeError, match="index"):
        patchmatch_vote(torch.stack([src, src], 1), z, torch.full((1, 1, 10, 10), 2))
    with pytest.raises(DTypeError, match="floating-point"):
        patchmatch_vote((src * 255).to(torch.uint8), z)
    with pytest.raises(ValueRangeError, match="weights"):
        patchmatch_vote(src, z, weights=-torch.ones(1, 1, 10, 10))
    with pytest.raises(ConfigError, match="odd"):
        PatchMatchVote(patch_size=2)
    with pytest.raises(ConfigError, match="size"):
        patchmatch_vote_completeness(src, z, size=(10,))
    with pytest.raises(ShapeError, match="offsets"):
        patchmatch_vote_completeness(torch.stack([src, src], 1), z, size=(10, 10))
    with pytest.raises(ShapeError, match="nnf_s2t"):
        bds_energy(src, src, z, z[..., :5])
