"""align.row_column: Guthier et al.'s row/column histogram NCC translation against synthetic ground truth."""

from __future__ import annotations

import pytest
import torch

from torchhdr.align import (
    AlignRowColumn,
    align_row_column,
    mtb_bitmaps,
    row_column_histograms,
)
from torchhdr.core.errors import ConfigError, DTypeError, ShapeError
from torchhdr.testing import synthetic_stack


def _stack(shifts, **kw):
    kw.setdefault("height", 96)
    kw.setdefault("width", 128)
    return synthetic_stack(frames=len(shifts[0]), stops=1.0, shifts=shifts, **kw)


@pytest.mark.parametrize("shifts", [[[[5, 2], [0, 0], [-3, -4]]], [[[2, -1], [0, 0], [-3, 2]]],
                                    [[[6, 3], [0, 0], [-2, -5]]]])
def test_recovers_small_shifts(shifts, device, dtype):
    s = _stack(shifts)
    out = align_row_column(s.images.to(device, dtype))
    assert out.dtype == torch.long and out.device.type == device.type
    assert torch.equal(out.cpu(), s.shifts)


def test_recovers_shifts_on_larger_frames():
    g = torch.Generator().manual_seed(3)
    exact = near = 0
    for t in range(4):
        sh = torch.randint(-24, 25, (1, 3, 2), generator=g)
        sh[:, 1] = 0
        s = synthetic_stack(height=240, width=320, frames=3, stops=1.0, shifts=sh, generator=t)
        err = (align_row_column(s.images) - s.shifts).abs().amax(dim=-1)[0, [0, 2]]
        exact += int((err == 0).sum())
        near += int((err <= 1).sum())
    # of 8 frames: a fast 1-D method, weaker than MTB (content entering / leaving the view changes the histograms)
    assert exact >= 5 and near >= 7


def test_histograms_count_white_and_black_pixels():
    x = torch.rand(2, 3, 3, 20, 30, generator=torch.Generator().manual_seed(0))
    rows, cols = row_column_histograms(x, exclude_range=2 / 255)
    tb, eb = mtb_bitmaps(x, exclude_range=2 / 255)
    white, black = (tb & eb)[:, :, 0], (~tb & eb)[:, :, 0]
    assert torch.equal(rows[:, :, 0], white.sum(-1).double()) and torch.equal(rows[:, :, 1], black.sum(-1).double())
    assert torch.equal(cols[:, :, 0], white.sum(-2).double()) and torch.equal(cols[:, :, 1], black.sum(-2).double())


def test_identical_and_constant_frames_give_zero_shift(generator):
    frame = torch.rand(1, 1, 3, 40, 56, generator=generator)
    assert not align_row_column(frame.expand(2, 3, 3, 40, 56)).any()
    assert not align_row_column(torch.full((1, 3, 3, 40, 56), 0.5)).any()
    assert not align_row_column(frame).any()  # N = 1


def test_batched_equals_per_stack():
    s = synthetic_stack(batch=3, height=96, width=128, frames=3, stops=1.0,
                        shifts=[[5, 2], [0, 0], [-3, -4]], generator=5)
    both = align_row_column(s.images)
    each = torch.cat([align_row_column(s.images[i : i + 1]) for i in range(3)])
    assert torch.equal(both, each)


def test_module_equals_function_and_bad_input():
    s = _stack([[[5, 2], [0, 0], [-3, -4]]])
    op = AlignRowColumn(max_shift=12, pairs="reference")
    assert torch.equal(op(s.images), align_row_column(s.images, max_shift=12, pairs="reference"))
    assert op.get_config() == {"exclude_range": 4 / 255, "max_shift": 12, "pairs": "reference", "reference": None}
    with pytest.raises(ShapeError):
        align_row_column(s.images[0])
    with pytest.raises(DTypeError):
        align_row_column(torch.zeros(1, 2, 1, 8, 8, dtype=torch.int32))
    with pytest.raises(ConfigError, match="max_shift"):
        AlignRowColumn(max_shift=-1)
    with pytest.raises(ConfigError, match="pairs"):
        align_row_column(s.images, pairs="chain")


def test_fft_ncc_equals_the_direct_sums():
    from torchhdr.align.row_column import _ncc_direct, _ncc_shift

    g = torch.Generator().manual_seed(0)
    ref = torch.rand(3, 2, 57, generator=g, dtype=torch.float64) * 10
    mov = torch.rand(3, 2, 57, generator=g, dtype=torch.float64) * 10
    centre = torch.tensor([0, 5, -7])
    best, val = _ncc_shift(ref, mov, centre, 20)
    offs = torch.arange(-20, 21)
    s = centre[:, None] + offs[offs.abs().argsort(stable=True)]
    direct = _ncc_direct(ref, mov, s)
    assert torch.equal(best, s[torch.arange(3), direct.argmax(dim=1)])
    assert torch.allclose(val, direct.max(dim=1).values, atol=1e-12)
