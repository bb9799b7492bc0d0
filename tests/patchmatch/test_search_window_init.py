"""patchmatch.search with the window measured around the initial field (refining a given NNF)."""

from __future__ import annotations

import pytest
import torch

from torchhdr.core.errors import ConfigError
from torchhdr.patchmatch import PatchMatchSearch, patchmatch_search

from ._texture import texture


def _pair(dx: int, dy: int, n: int = 32, seed: int = 0):
    m = 8
    big = texture(n + 2 * m, n + 2 * m, seed)
    src = big[:, :, m : m + n, m : m + n].contiguous()
    tgt = big[:, :, m + dy : m + dy + n, m + dx : m + dx + n].contiguous()
    return tgt, src


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_window_from_init_refines_a_far_field_and_stays_near_it(device, dtype):
    dx, dy, n, p, win = 7, -6, 32, 3, 2
    tgt, src = _pair(dx, dy, n)
    tgt, src = tgt.to(device, dtype), src.to(device, dtype)
    # initial field one pixel off the true (large) offset: refining it finds the truth, within `win` of the init
    init = torch.tensor([dx - 1, dy + 1], device=device).view(1, 2, 1, 1).expand(1, 2, n, n).contiguous()
    g = torch.Generator(device=device).manual_seed(0)
    off, _cost = patchmatch_search(tgt, src, init, patch_size=p, iterations=2, window=win, window_from_init=True,
                                  generator=g)
    r = p // 2
    # target pixels whose true source patch lies inside the source
    x = torch.arange(n, device=device)
    v = ((x + dy >= r) & (x + dy <= n - 1 - r))[:, None] & ((x + dx >= r) & (x + dx <= n - 1 - r))[None, :]
    assert ((off[0, 0] == dx) & (off[0, 1] == dy))[v].double().mean() >= 0.98
    # every match within the window around the init (centres clamped into the source where the init leaves it)
    cx = (torch.arange(n, device=device) + init[0, 0]).clamp(r, n - 1 - r)
    cy = (torch.arange(n, device=device)[:, None] + init[0, 1]).clamp(r, n - 1 - r)
    mx = torch.arange(n, device=device) + off[0, 0]
    my = torch.arange(n, device=device)[:, None] + off[0, 1]
    assert int((mx - cx).abs().max()) <= win and int((my - cy).abs().max()) <= win
    # the plain window (around zero) cannot reach this offset at all
    off0, _ = patchmatch_search(tgt, src, init, patch_size=p, iterations=2, window=win, generator=g)
    assert int(off0.abs().max()) <= win


def test_window_from_init_without_init_or_window_is_the_plain_search():
    tgt, src = _pair(3, 2)
    a = patchmatch_search(tgt, src, patch_size=3, iterations=2, window=4, generator=torch.Generator().manual_seed(1))
    b = patchmatch_search(tgt, src, patch_size=3, iterations=2, window=4, window_from_init=True,
                          generator=torch.Generator().manual_seed(1))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    with pytest.raises(ConfigError, match="window_from_init"):
        patchmatch_search(tgt, src, window=2, window_from_init=1)
    with pytest.raises(ConfigError, match="window_from_init"):
        PatchMatchSearch(window_from_init="yes")
    assert PatchMatchSearch(window=3, window_from_init=True).get_config()["window_from_init"] is True
