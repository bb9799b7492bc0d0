"""align.mtb: median threshold bitmap alignment (Ward 2003) against synthetic ground truth and cv2.AlignMTB.

The full accuracy targets (30+ trials at 512x384 and 160x120) are measured by tests/align/measure_targets.py;
here a few small stacks check the same property fast.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchhdr.align import (
    AlignMTB,
    align_mtb,
    apply_shifts,
    mtb_bitmaps,
    mtb_grey,
    mtb_shift,
)
from torchhdr.core.errors import ConfigError, DTypeError, ShapeError, ValueRangeError
from torchhdr.testing import synthetic_stack

from ..conftest import DATA, need

cv2 = pytest.importorskip("cv2")


def _shaken(seed: int, n: int = 3, h: int = 96, w: int = 128, stops: float = 1.0, amp: int = 16, batch: int = 1):
    g = torch.Generator().manual_seed(seed)
    sh = torch.randint(-amp, amp + 1, (batch, n, 2), generator=g)
    sh[:, n // 2] = 0
    return synthetic_stack(batch=batch, height=h, width=w, frames=n, stops=stops, shifts=sh,
                           noise=(0.002, 0.001), generator=seed)


def _cv_shifts(frames_rgb: torch.Tensor, max_bits: int = 6, exclude: int = 4) -> list[list[int]]:
    """cv2.AlignMTB on (N, 3, H, W) RGB float frames: the shift of every frame to the middle one (BGR uint8 input,
    grey as AlignMTB.process makes it)."""
    align = cv2.createAlignMTB(max_bits, exclude, True)
    bgr = [(f.permute(1, 2, 0).double().numpy() * 255 + 0.5).astype(np.uint8)[..., ::-1].copy() for f in frames_rgb]
    grey = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in bgr]
    p = len(grey) // 2
    return [[0, 0] if i == p else list(align.calculateShift(grey[p], grey[i])) for i in range(len(grey))]


@pytest.mark.parametrize("seed,n,stops", [(0, 3, 1.0), (1, 3, 2.0), (2, 5, 1.0), (3, 5, 2.0)])
def test_robust_recovers_synthetic_shifts(seed, n, stops, device, dtype):
    s = _shaken(seed, n=n, stops=stops)
    images = s.images.to(device, dtype)
    shifts = align_mtb(images)
    assert shifts.dtype == torch.long and shifts.device.type == device.type and shifts.shape == (1, n, 2)
    assert torch.equal(shifts.cpu(), s.shifts)


def test_robust_large_shifts_small_frames():
    # +-32 px on 160x120 frames: OpenCV's pyramid fails most of these (5/30 in the issue)
    for seed in (10, 11):
        s = _shaken(seed, n=3, h=120, w=160, amp=32)
        assert torch.equal(align_mtb(s.images), s.shifts)


def test_aligned_frames_match_the_reference():
    s = _shaken(4)
    aligned, mask = apply_shifts(s.images, align_mtb(s.images))
    ref = s.images[:, s.reference]
    for n in range(3):
        m = mask[0, n].expand_as(ref[0])
        # same scene points; only the exposure differs, so the median threshold bitmaps agree
        tb, _ = mtb_bitmaps(aligned[:, n : n + 1])
        tr, _ = mtb_bitmaps(ref[:, None])
        agree = (tb[0, 0, 0] == tr[0, 0, 0])[m[0]].float().mean()
        assert agree > 0.97


@pytest.mark.parametrize("h,w", [(120, 160), (97, 131), (240, 320), (64, 64), (72, 200)])
def test_opencv_preset_equals_cv2_on_synthetic_frames(h, w):
    s = _shaken(h + w, n=5, h=h, w=w, amp=20)
    ours = align_mtb(s.images, method="opencv", pairs="reference")
    assert ours[0].tolist() == _cv_shifts(s.images[0])


def test_opencv_preset_equals_cv2_with_other_parameters():
    s = _shaken(7, n=3, h=100, w=150, amp=10)
    ours = align_mtb(s.images, method="opencv", pairs="reference", max_bits=4, exclude_range=2 / 255)
    assert ours[0].tolist() == _cv_shifts(s.images[0], max_bits=4, exclude=2)


def _memorial() -> torch.Tensor:
    from torchhdr.io import read_stack

    need(DATA / "stacks" / "memorial" / "stack.yaml")
    return read_stack(DATA / "stacks" / "memorial").images.float()  # (16, 3, 768, 512)


def test_opencv_preset_equals_cv2_on_memorial(data_dir):
    frames = _memorial()
    for sub in (frames[5:10], frames[3:6], frames[7:12]):
        small = sub[..., ::2, ::2].contiguous()  # 384x256: keeps the test fast
        assert align_mtb(small[None], method="opencv", pairs="reference")[0].tolist() == _cv_shifts(small)


def test_memorial_with_known_shifts(data_dir):
    frames = _memorial()[6:11]  # 1/2 s ... 1/32 s, 1 stop apart
    known = torch.tensor([[[13, -7], [-4, 21], [0, 0], [-25, -3], [9, 30]]])
    m = 32
    h, w = frames.shape[-2] - 2 * m, frames.shape[-1] - 2 * m

    def crop(shifts):  # frame n sees the scene at p + shift_n: the window moves by the shift
        return torch.stack([frames[i, :, m + int(dy) : m + int(dy) + h, m + int(dx) : m + int(dx) + w]
                            for i, (dx, dy) in enumerate(shifts[0].tolist())])[None]

    natural = align_mtb(crop(torch.zeros_like(known)))  # the camera's own (sub-)pixel offsets between frames
    assert natural.abs().max() <= 1
    assert torch.equal(align_mtb(crop(known)) - natural, known)


def test_identical_frames_give_zero_shift(generator):
    frame = torch.rand(1, 1, 3, 96, 128, generator=generator)
    images = frame.expand(2, 3, 3, 96, 128)
    for method in ("robust", "opencv"):
        shifts, quality = mtb_shift(images, method=method)
        assert not shifts.any()
        assert torch.allclose(quality, torch.ones_like(quality))


def test_constant_frames_give_zero_shift_and_zero_quality():
    images = torch.full((1, 3, 3, 40, 56), 0.5)
    shifts, quality = mtb_shift(images)
    assert not shifts.any()
    assert quality[0].tolist() == [0.0, 1.0, 0.0]  # documented: nothing to compare -> quality 0


def test_single_frame_gives_zero_shift():
    assert align_mtb(torch.rand(2, 1, 3, 16, 16)).tolist() == [[[0, 0]], [[0, 0]]]


def test_batched_equals_per_stack():
    s = _shaken(5, n=3, batch=3, amp=12)
    both = align_mtb(s.images)
    each = torch.cat([align_mtb(s.images[i : i + 1]) for i in range(3)])
    assert torch.equal(both, each)
    assert torch.equal(both, s.shifts)
    both_cv = align_mtb(s.images, method="opencv")
    each_cv = torch.cat([align_mtb(s.images[i : i + 1], method="opencv") for i in range(3)])
    assert torch.equal(both_cv, each_cv)


def test_reference_and_pairs_options():
    s = _shaken(6, n=3)
    # another reference: the shifts are relative to frame 0
    sh0 = align_mtb(s.images, reference=0)
    assert torch.equal(sh0, s.shifts - s.shifts[:, :1])
    assert torch.equal(align_mtb(s.images, pairs="reference"), s.shifts)
    assert torch.equal(align_mtb(s.images, reference=-3), sh0)


def test_mtb_bitmaps_exact_median_and_cv2_bitmaps(generator):
    x = (torch.rand(2, 2, 3, 7, 9, generator=generator) * 255).round() / 255
    grey = mtb_grey(x)
    tb, eb = mtb_bitmaps(x, exclude_range=3 / 255)
    for b in range(2):
        for n in range(2):
            g = grey[b, n].flatten().sort().values
            med = int(g[(g.numel() + 1) // 2 - 1])  # the ceil(HW / 2)-th smallest value
            assert torch.equal(tb[b, n, 0], grey[b, n] > med)
            assert torch.equal(eb[b, n, 0], (grey[b, n].int() - med).abs() > 3)
    # method="opencv": cv2.AlignMTB.computeBitmaps on OpenCV's own grey image
    align = cv2.createAlignMTB(6, 3, True)
    tb, eb = mtb_bitmaps(x, exclude_range=3 / 255, method="opencv")
    for b in range(2):
        for n in range(2):
            bgr = (x[b, n].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)[..., ::-1].copy()
            g = cv2.cvtColor(bgr, cv2.COLOR_RGB2GRAY)
            assert np.array_equal(mtb_grey(x, method="opencv")[b, n].numpy(), g)
            ctb, ceb = align.computeBitmaps(g)
            assert np.array_equal(tb[b, n, 0].numpy(), ctb > 0)
            assert np.array_equal(eb[b, n, 0].numpy(), ceb > 0)


def test_module_equals_function_and_config():
    s = _shaken(8)
    op = AlignMTB(method="robust", max_shift=24, candidates=2)
    assert torch.equal(op(s.images), align_mtb(s.images, max_shift=24, candidates=2))
    cfg = op.get_config()
    assert cfg["max_shift"] == 24 and cfg["pairs"] == "neighbour" and "max_shift=24" in repr(op)


def test_input_not_modified():
    s = _shaken(9)
    before = s.images.clone()
    align_mtb(s.images)
    align_mtb(s.images, method="opencv")
    assert torch.equal(s.images, before)


def test_bad_input_raises_typed_errors():
    x = torch.rand(1, 3, 3, 16, 16)
    with pytest.raises(ShapeError, match="B, N, C, H, W"):
        align_mtb(x[0])
    with pytest.raises(DTypeError):
        align_mtb((x * 255).to(torch.int16))  # uint8 codes are accepted (tests/align/test_uint8_codes.py)
    with pytest.raises(ValueRangeError):
        align_mtb(x + 1.0)
    with pytest.raises(ConfigError, match="method"):
        align_mtb(x, method="sift")
    with pytest.raises(ConfigError, match="reference"):
        align_mtb(x, reference=3)
    with pytest.raises(ConfigError, match="exclude_range"):
        AlignMTB(exclude_range=2.0)
    with pytest.raises(ConfigError, match="max_bits"):
        AlignMTB(max_bits=0)
    with pytest.raises(ConfigError, match="pairs"):
        AlignMTB(pairs="all")
    with pytest.raises(ConfigError, match="reference"):
        AlignMTB(reference=1.5)


def test_smooth_scene_needs_more_than_four_top_level_candidates():
    # a smooth scene whose true basin is not among the 4 best 24x32 top-level shifts (found: (6, 16), XOR
    # agreement 0.989, against 1.0 at the truth); the default 8 candidates recover it
    s = synthetic_stack(batch=2, height=384, width=512, frames=3, stops=1.0, shifts=[[3, -2], [0, 0], [-5, 4]],
                        generator=torch.Generator().manual_seed(1))
    assert not torch.equal(align_mtb(s.images, candidates=4), s.shifts)
    assert torch.equal(align_mtb(s.images), s.shifts)
