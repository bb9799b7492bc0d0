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
