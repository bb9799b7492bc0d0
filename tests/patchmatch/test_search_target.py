"""patchmatch.search at the issue's size: a textured 256x256 pair, translated or rotated by 10 degrees (slow)."""

from __future__ import annotations

import pytest
import torch

from torchhdr.patchmatch import patch_cost, patchmatch_search

from ._texture import rotated, texture

N, P = 256, 7
R = P // 2


@pytest.mark.slow
def test_translated_256():
    dx, dy = 5, 3
    big = texture(N + 8, N + 8, 0)
    src, tgt = big[..., :N, :N].contiguous(), big[..., dy : dy + N, dx : dx + N].contiguous()
    off, _ = patchmatch_search(tgt, src, patch_size=P, iterations=5, generator=torch.Generator().manual_seed(0))
    x = torch.arange(N)
    v = ((x + dy >= R) & (x + dy <= N - 1 - R))[:, None] & ((x + dx >= R) & (x + dx <= N - 1 - R))[None, :]
    assert ((off[0, 0] == dx) & (off[0, 1] == dy))[v].double().mean() >= 0.95


@pytest.mark.slow
def test_rotated_10_degrees_256():
    src = texture(N, N, 0)
    tgt, ox, oy = rotated(src, 10.0)
    off, cost = patchmatch_search(tgt, src, patch_size=P, iterations=5, generator=torch.Generator().manual_seed(0))
    sx, sy = ox + torch.arange(N), oy + torch.arange(N)[:, None]
    v = (sx.round() >= R) & (sx.round() <= N - 1 - R) & (sy.round() >= R) & (sy.round() <= N - 1 - R)
    # within one pixel of the exact sub-pixel correspondence (one of its two integer neighbours per axis); the
    # nearest integer is not a fair target: at ~13% of the pixels of this rotated pair another integer centre has a
    # lower patch SSD, and the search returns that one (its cost never exceeds the rounded truth's, below)
    within = ((off[0, 0] - ox).abs() < 1) & ((off[0, 1] - oy).abs() < 1)
    assert within[v].double().mean() >= 0.95
    truth = torch.stack([ox.round(), oy.round()]).long()[None]
    assert (cost <= patch_cost(tgt, src, truth, patch_size=P) + 1e-6)[0, 0][v].double().mean() >= 0.99
