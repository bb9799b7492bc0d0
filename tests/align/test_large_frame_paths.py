"""The large-frame code paths of align.mtb / align.row_column, exercised on small frames by shrinking their size
thresholds: the blocked check-and-grey pass and the row/column histogram subsample."""

from __future__ import annotations

import pytest
import torch

import torchhdr.align.mtb as mtb
import torchhdr.align.row_column as rc
from torchhdr.align import align_mtb, align_row_column
from torchhdr.core.errors import ValueRangeError
from torchhdr.testing import synthetic_stack


@pytest.mark.parametrize("method", ["robust", "opencv"])
def test_blocked_check_and_grey_equals_plain(monkeypatch, method):
    x = torch.rand(1, 3, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    plain = mtb._grey(x, method)
    monkeypatch.setattr(mtb, "_CHUNK_BYTES", 4096)
    assert torch.equal(mtb._checked_grey(x, method), plain)
    for bad in (float("nan"), 1.5, -0.1, float("inf")):
        y = x.clone()
        y[0, 1, 2, 40, 7] = bad
        with pytest.raises(ValueRangeError):
            mtb._checked_grey(y, method)
        with pytest.raises(ValueRangeError):
            align_mtb(y)


def test_row_column_subsample_recovers_shifts(monkeypatch):
    s = synthetic_stack(height=240, width=320, frames=3, stops=1.0, shifts=[[6, -3], [0, 0], [-4, 5]], generator=2)
    full = align_row_column(s.images, max_shift=16)
    monkeypatch.setattr(rc, "_SAMPLE_PIXELS", 30000)
    assert rc._sample_step(240, 320) == 2  # every second band of 64 rows / columns
    sub = align_row_column(s.images, max_shift=16)
    assert sub[0].tolist() == [[6, -3], [0, 0], [-4, 5]]
    assert torch.equal(sub, full)


def test_blocked_check_accepts_negative_zero_and_float64(monkeypatch):
    monkeypatch.setattr(mtb, "_CHUNK_BYTES", 4096)
    for dtype in (torch.float32, torch.float64):
        x = torch.rand(1, 3, 3, 64, 64, generator=torch.Generator().manual_seed(1), dtype=dtype)
        x[0, 0, 0, 3, 3] = -0.0  # a valid value whose bit pattern is negative: the float check decides
        x[0, 2, 1, 9, 9] = 1.0
        assert torch.equal(mtb._checked_grey(x, "robust"), mtb._grey(x, "robust"))


@pytest.mark.parametrize("step", [2, 3, 5])
@pytest.mark.parametrize("moves", ["nine", "top"])
def test_sampled_row_counts_equal_full_bitmap_counts(step, moves):
    """The large-level path (bitmaps of the compared rows only) gives exactly the counts of the full bitmaps."""
    g = torch.Generator().manual_seed(step)
    frames = (torch.rand(4, 45, 203, generator=g) * 256).to(torch.uint8)
    frames[3] = 200  # a constant frame: nothing outside the exclusion band
    i_ref, i_mov = torch.tensor([1, 1, 2, 0]), torch.tensor([0, 2, 3, 1])
    base = torch.tensor([[3, -2], [-70, 5], [0, 40], [130, -44]])  # shifts past the word and frame borders
    mv = mtb._NINE_CENTRE if moves == "nine" else mtb._LOCAL_TOP
    ref, mov = mtb._unique_words(frames, 4, i_ref, i_mov)
    full = mtb._errors_local(ref, mov, base, mv, True, step)
    rows = mtb._sampled_counts(frames, i_ref, i_mov, base, mv, 4, step)
    for a, b in zip(full, rows):
        assert torch.equal(a, b)


@pytest.mark.parametrize("width", [1, 7, 64, 67, 200])
@pytest.mark.parametrize("exclude", [0, 1, 4, 200])
def test_scalar_threshold_words_equal_packed_comparisons(monkeypatch, width, exclude):
    monkeypatch.setattr(mtb, "_SCALAR_THRESHOLD_PIXELS", 1)
    g = (torch.rand(6, 9, width, generator=torch.Generator().manual_seed(width)) * 256).to(torch.uint8)
    g[0], g[1] = 0, 255
    med = torch.tensor([0, 255, 3, 128, 250, 77])
    tb, eb = mtb._threshold(g, med, exclude)
    words = mtb._threshold_words(g, med, exclude)
    assert torch.equal(words[0], mtb._pack(tb)) and torch.equal(words[1], mtb._pack(eb))


def test_large_frame_mtb_paths_recover_shifts(monkeypatch):
    """align.mtb with the sampled-row and scalar-threshold paths switched on for a small frame."""
    s = synthetic_stack(height=192, width=256, frames=3, stops=1.0, shifts=[[3, -2], [0, 0], [-3, 1]], generator=3)
    plain = align_mtb(s.images, max_shift=3)  # below 2% of the short side: global medians (the large-frame mode)
    monkeypatch.setattr(mtb, "_SAMPLE_PIXELS", 4096)  # step 12 at full resolution
    monkeypatch.setattr(mtb, "_SCALAR_THRESHOLD_PIXELS", 64)
    assert mtb._row_step(192 * 256) == 12
    calls = []
    sampled_counts = mtb._sampled_counts
    monkeypatch.setattr(mtb, "_sampled_counts", lambda *a: calls.append(1) or sampled_counts(*a))
    sampled = align_mtb(s.images, max_shift=3)
    assert calls  # the sampled-row path ran
    assert sampled[0].tolist() == [[3, -2], [0, 0], [-3, 1]]
    assert torch.equal(sampled, plain)


def test_row_column_axis_counts_equal_comparisons():
    g = (torch.rand(4, 300, 37, generator=torch.Generator().manual_seed(4)) * 256).to(torch.uint8)
    hi, lo = rc._levels(torch.tensor([0, 255, 100, 30]), 4)
    for dim in (1, 2):
        ref = torch.stack([(g > hi).sum(dim), (g < lo).sum(dim)], 1).double()
        assert torch.equal(rc._axis_counts(g, hi, lo, dim), ref)
