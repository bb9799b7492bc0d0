"""align.mtb / align.row_column on uint8 codes: the grey levels are exact, and the shifts equal those of the float
frames ``z / 255`` (and the ground truth); align.mtb_rotation / align.homography / align.warp on codes give the
float frames' result (warped by shifts, codes stay codes)."""

from __future__ import annotations

import pytest
import torch

import torchhdr.align.mtb as mtb
import torchhdr.align.row_column as rc
from torchhdr.align import align_homography, align_mtb, align_mtb_rotation, align_row_column, warp, mtb_bitmaps, mtb_grey, mtb_shift, row_column_histograms
from torchhdr.core.errors import ConfigError, DTypeError, ShapeError
from torchhdr.testing import synthetic_stack


def _codes(x: torch.Tensor) -> torch.Tensor:
    return x.mul(255.0).round_().to(torch.uint8)


def _all_triplets() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    c = torch.arange(256, dtype=torch.uint8)
    r, g, b = torch.meshgrid(c, c, c, indexing="ij")
    return r.reshape(256, -1), g.reshape(256, -1), b.reshape(256, -1)


@pytest.mark.parametrize("weights", [mtb._LUMA_FIXED, mtb._LUMA_FIXED[::-1]])
def test_fixed_point_luma_is_exact_for_every_triplet(weights):
    r, g, b = _all_triplets()
    out = torch.empty_like(r)
    tmp = [torch.empty(r.shape, dtype=torch.int16) for _ in range(5)]
    mtb._fixed_luma(r, g, b, weights, out, tmp)
    wr, wg, wb = weights
    expect = (r.to(torch.int32) * wr + g.to(torch.int32) * wg + b.to(torch.int32) * wb + 16384) >> 15
    assert torch.equal(out, expect.to(torch.uint8))


def test_opencv_grey_of_codes_equals_grey_of_float_frames_for_every_triplet():
    r, g, b = _all_triplets()
    codes = torch.stack([r, g, b]).reshape(1, 1, 3, 256, -1)
    assert torch.equal(mtb_grey(codes, method="opencv"), mtb_grey(codes.float() / 255.0, method="opencv"))
    robust = mtb_grey(codes)  # the same weights in RGB order; at most one level from the float luma
    diff = (robust.to(torch.int16) - mtb_grey(codes.float() / 255.0).to(torch.int16)).abs()
    assert int(diff.max()) == 1 and float((diff > 0).double().mean()) < 0.002


@pytest.mark.parametrize("channels", [1, 2, 3, 4])
@pytest.mark.parametrize("block", [None, 512])
def test_grey_of_codes_any_channel_count_and_blocking(monkeypatch, channels, block):
    if block is not None:
        monkeypatch.setattr(mtb, "_CODE_BLOCK", block)  # several row blocks per frame
    u = torch.randint(0, 256, (2, 3, channels, 37, 53), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    grey = mtb_grey(u)
    assert grey.shape == (2, 3, 37, 53) and grey.dtype == torch.uint8
    if channels == 1:
        assert torch.equal(grey, u[:, :, 0])
    elif channels == 3:
        w = torch.tensor(mtb._LUMA_FIXED).reshape(1, 1, 3, 1, 1)
        assert torch.equal(grey, ((u.to(torch.int32) * w).sum(2) + 16384 >> 15).to(torch.uint8))
    else:
        expect = (u.to(torch.int32).sum(2) + channels // 2) // channels
        assert torch.equal(grey, expect.to(torch.uint8))
    assert torch.equal(mtb_grey(u, method="opencv"), mtb_grey(u.float() / 255.0, method="opencv"))
    before = u.clone()
    mtb_bitmaps(u)
    assert torch.equal(u, before)  # input untouched


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shifts_of_codes_equal_shifts_of_float_frames(device, seed):
    g = torch.Generator().manual_seed(seed)
    sh = torch.randint(-12, 13, (2, 3, 2), generator=g)
    sh[:, 1] = 0
    s = synthetic_stack(batch=2, height=120, width=160, frames=3, stops=1.0, shifts=sh, generator=seed)
    u = _codes(s.images).to(device)
    f = u.float() / 255.0
    for method in ("robust", "opencv"):
        assert torch.equal(align_mtb(u, method=method), align_mtb(f, method=method))
    shifts, quality = mtb_shift(u)
    assert torch.equal(shifts.cpu(), s.shifts) and bool((quality > 0.8).all())
    assert torch.equal(align_row_column(u).cpu(), align_row_column(f).cpu())
    rows, cols = row_column_histograms(u)
    rows_f, cols_f = row_column_histograms(f)
    assert rows.shape == rows_f.shape and cols.shape == cols_f.shape


def test_row_column_sampled_bands_of_codes(monkeypatch):
    monkeypatch.setattr(rc, "_SAMPLE_PIXELS", 30000)  # the large-frame band subsample on small frames
    for width in (320, 300):  # all bands full / a partial last column band
        s = synthetic_stack(height=240, width=width, frames=3, stops=1.0, shifts=[[5, -3], [0, 0], [-4, 6]])
        u = _codes(s.images)
        for dim in (3, 4):
            length = u.shape[dim]
            plain = torch.cat([mtb._grey(u.narrow(dim, i, min(rc._BAND, length - i)), "robust")
                               for i in range(0, length, 2 * rc._BAND)], dim=dim - 1)
            assert torch.equal(rc._band_grey(u, dim, 2), plain)
        assert torch.equal(align_row_column(u), s.shifts)
        assert torch.equal(align_row_column(u), align_row_column(u.float() / 255.0))


@pytest.mark.parametrize("width", [8, 64, 2040, 2048, 4096])
def test_word_row_sums_equal_byte_sums(width):
    x = (torch.rand(3, 5, width, generator=torch.Generator().manual_seed(width)) > 0.3).view(torch.uint8)
    assert torch.equal(rc._byte_sum(x, 2, torch.int32), x.sum(dim=2, dtype=torch.int32))
    assert torch.equal(rc._byte_sum(x[..., 1:], 2, torch.int32), x[..., 1:].sum(dim=2, dtype=torch.int32))


def test_bad_code_stacks_raise():
    with pytest.raises(DTypeError, match="uint8"):
        align_mtb(torch.zeros(1, 3, 3, 16, 16, dtype=torch.int16))
    with pytest.raises(DTypeError, match="uint8"):
        align_row_column(torch.zeros(1, 3, 3, 16, 16, dtype=torch.int32))
    with pytest.raises(ShapeError):
        align_mtb(torch.zeros(3, 3, 16, 16, dtype=torch.uint8))
    with pytest.raises(ShapeError):
        align_row_column(torch.zeros(1, 0, 3, 16, 16, dtype=torch.uint8))
    one = torch.zeros(1, 1, 3, 16, 16, dtype=torch.uint8)
    assert torch.equal(align_mtb(one), torch.zeros(1, 1, 2, dtype=torch.long))


def test_warp_by_shifts_keeps_codes_and_fills_with_the_code_of_fill():
    s = synthetic_stack(height=30, width=41, shifts=[[3, -2], [0, 0], [-1, 4]],
                        generator=torch.Generator().manual_seed(2))
    z = _codes(s.images)
    x = z.to(torch.float32) / 255.0
    for fill in (0.0, 0.5, 1.0):
        got, mask = warp(z, s.shifts, fill=fill)
        want, want_mask = warp(x, s.shifts, fill=fill)
        assert got.dtype == torch.uint8 and torch.equal(mask, want_mask) and not mask.all()
        inside = mask.expand_as(got)
        assert torch.equal(got[inside].to(torch.float32) / 255.0, want[inside])
        assert (got[~inside] == round(255 * fill)).all()
    cropped, cmask = warp(z, s.shifts, crop=True)
    assert cropped.dtype == torch.uint8 and cmask.all()
    assert torch.equal(cropped.to(torch.float32) / 255.0, warp(x, s.shifts, crop=True)[0])
    for fill in (-0.1, 1.5, float("nan")):
        with pytest.raises(ConfigError, match=r"fill must lie in \[0, 1\]"):
            warp(z, s.shifts, fill=fill)
    assert z.equal(_codes(s.images))  # input not modified


@pytest.mark.parametrize("estimate", [align_mtb_rotation, align_homography])
def test_homography_estimates_and_warps_of_codes_equal_the_float_frames(estimate):
    s = synthetic_stack(height=96, width=128, shifts=[[2, -1], [0, 0], [-3, 1]],
                        generator=torch.Generator().manual_seed(5))
    z = _codes(s.images)
    x = z.to(torch.float32) / 255.0
    hz, hx = estimate(z), estimate(x)
    assert hz.dtype == torch.float32 and torch.equal(hz, hx)
    wz, mz = warp(z, homography=hz, transform="homography")
    wx, mx = warp(x, homography=hx, transform="homography")
    assert wz.dtype == torch.float32 and torch.equal(wz, wx) and torch.equal(mz, mx)
    flow = torch.zeros(1, 3, 2, 96, 128)
    flow[:, :, 0] = 0.5
    fz, _ = warp(z, flow=flow, transform="flow")
    assert fz.dtype == torch.float32 and torch.equal(fz, warp(x, flow=flow, transform="flow")[0])
