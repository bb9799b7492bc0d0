"""align.warp: integer shifts, homographies and dense flows with valid masks; the aligned pipeline."""

from __future__ import annotations

import math

import pytest
import torch

from torchhdr.align import (
    Warp,
    apply_shifts,
    common_valid_region,
    crop_to_valid,
    warp,
    warp_flow,
    warp_homography,
    warp_shifts,
)
from torchhdr.core.errors import ConfigError, DTypeError, ShapeError
from torchhdr.testing import shift_frames, synthetic_stack


def _translation(shifts: torch.Tensor, dtype=torch.float64) -> torch.Tensor:
    """Homographies reading frame(x - dx, y - dy): the same warp as apply_shifts."""
    b, n, _ = shifts.shape
    hom = torch.eye(3, dtype=dtype).repeat(b, n, 1, 1)
    hom[..., 0, 2] = -shifts[..., 0].to(dtype)
    hom[..., 1, 2] = -shifts[..., 1].to(dtype)
    return hom


SHIFTS = torch.tensor([[[3, -2], [0, 0], [-5, 4]], [[0, 7], [1, 1], [-9, -9]]])


def test_apply_shifts_realigns_synthetic_frames(device, dtype):
    s = synthetic_stack(frames=3, height=40, width=56, shifts=[[3, -2], [0, 0], [-5, 4]], generator=1)
    images = s.images.to(device, dtype)
    aligned, mask = apply_shifts(images, s.shifts.to(device))
    assert aligned.dtype == dtype and mask.dtype == torch.bool and mask.shape == (1, 3, 1, 40, 56)
    ref = images[:, 1:2].expand_as(aligned)
    # same scene points wherever the mask is valid; exposure differs, so compare frame 1 with itself only
    assert torch.equal(aligned[:, 1], images[:, 1])
    exp_mask = shift_frames(images, s.shifts.to(device))[1]
    assert torch.equal(mask, exp_mask)
    assert torch.equal(aligned, shift_frames(images, s.shifts.to(device))[0])
    assert not aligned[~mask.expand_as(aligned)].any()  # fill 0
    del ref


def test_masks_are_correct_at_borders():
    images = torch.rand(2, 3, 2, 10, 12)
    out, mask = apply_shifts(images, SHIFTS)
    for b in range(2):
        for n in range(3):
            dx, dy = SHIFTS[b, n].tolist()
            m = mask[b, n, 0]
            cols = torch.arange(12)
            rows = torch.arange(10)
            exp = ((rows - dy >= 0) & (rows - dy < 10))[:, None] & ((cols - dx >= 0) & (cols - dx < 12))[None]
            assert torch.equal(m, exp)
            assert int(m.sum()) == (10 - abs(dy)) * (12 - abs(dx))
    # values are copied exactly, no resampling
    assert torch.equal(out[0, 0, :, 0, 3:], images[0, 0, :, 2, :9])


def test_crop_to_common_valid_region():
    images = torch.rand(2, 3, 2, 20, 24)
    out, mask = apply_shifts(images, SHIFTS, crop=True)
    # x: dx in {3, 0, -5, 0, 1, -9} -> [3, 24 - 9); y: dy in {-2, 0, 4, 7, 1, -9} -> [7, 20 - 9)
    assert out.shape == (2, 3, 2, 4, 12) and bool(mask.all())
    assert common_valid_region(apply_shifts(images, SHIFTS)[1]) == (7, 11, 3, 15)
    assert warp_shifts(images, SHIFTS, crop=True)[0].shape == out.shape


def test_common_valid_region_of_a_rotated_mask():
    hom = torch.tensor([[math.cos(0.05), -math.sin(0.05), 2.0], [math.sin(0.05), math.cos(0.05), -1.0], [0, 0, 1]])
    _, mask = warp_homography(torch.rand(1, 1, 1, 40, 50), hom)
    y0, y1, x0, x1 = common_valid_region(mask)
    assert bool(mask[..., y0:y1, x0:x1].all()) and (y1 - y0) * (x1 - x0) > 0.7 * 40 * 50
    assert common_valid_region(torch.zeros(1, 1, 1, 4, 4, dtype=torch.bool)) == (0, 0, 0, 0)
    out, m2 = crop_to_valid(torch.rand(1, 1, 3, 40, 50), mask)
    assert out.shape[-2:] == (y1 - y0, x1 - x0) and bool(m2.all())


def test_homography_translation_equals_apply_shifts(device, dtype):
    images = torch.rand(2, 3, 3, 12, 16, dtype=dtype, device=device)
    a, ma = apply_shifts(images, SHIFTS.to(device))
    b, mb = warp_homography(images, _translation(SHIFTS, dtype).to(device))
    assert torch.equal(ma, mb)
    assert torch.equal(a, b)  # integer coordinates: exact copies


def test_homography_rotation_property():
    # a smooth image defined analytically: warping by a rotation samples the rotated function
    h, w = 32, 40
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")

    def f(x, y):
        return 0.5 + 0.2 * torch.sin(x / 5.0) * torch.cos(y / 7.0)

    img = f(xs, ys).reshape(1, 1, 1, h, w)
    th = math.radians(3.0)
    hom = torch.tensor([[math.cos(th), -math.sin(th), 1.5], [math.sin(th), math.cos(th), -0.5], [0, 0, 1]],
                       dtype=torch.float64)
    out, mask = warp_homography(img, hom)
    qx = hom[0, 0] * xs + hom[0, 1] * ys + hom[0, 2]
    qy = hom[1, 0] * xs + hom[1, 1] * ys + hom[1, 2]
    inside = (qx >= 0) & (qx <= w - 1) & (qy >= 0) & (qy <= h - 1)
    assert torch.equal(mask[0, 0, 0], inside)
    err = (out[0, 0, 0] - f(qx, qy))[inside].abs().max()
    assert err < 2e-3  # bilinear interpolation error of this smooth function
    assert not out[0, 0, 0][~inside].any()


def test_flow_constant_integer_equals_apply_shifts(device, dtype):
    images = torch.rand(2, 3, 3, 12, 16, dtype=dtype, device=device)
    flow = -SHIFTS.to(device, dtype)[..., None, None].expand(2, 3, 2, 12, 16)
    a, ma = apply_shifts(images, SHIFTS.to(device))
    b, mb = warp_flow(images, flow)
    assert torch.equal(ma, mb) and torch.equal(a, b)
    # single images (B, C, H, W) with (B, 2, H, W) flows
    c, mc = warp_flow(images[:, 0], flow[:, 0])
    assert torch.equal(c, a[:, 0]) and torch.equal(mc, ma[:, 0])


def test_flow_half_pixel_is_bilinear():
    img = torch.arange(20.0, dtype=torch.float64).reshape(1, 1, 1, 4, 5)
    flow = torch.zeros(1, 1, 2, 4, 5, dtype=torch.float64)
    flow[:, :, 0] = 0.5
    flow[:, :, 1] = 0.25
    out, mask = warp_flow(img, flow)
    # out(x, y) = img(x + 0.5, y + 0.25) = 5 (y + 0.25) + x + 0.5 (img is linear)
    exp = 5 * (torch.arange(4.0)[:, None] + 0.25) + torch.arange(5.0) + 0.5
    assert torch.allclose(out[0, 0, 0][mask[0, 0, 0]], exp.double()[mask[0, 0, 0]])
    assert mask[0, 0, 0, :, -1].sum() == 0 and mask[0, 0, 0, -1].sum() == 0


def test_bilinear_warps_are_differentiable():
    img = torch.rand(1, 1, 1, 5, 6, dtype=torch.float64, requires_grad=True)
    flow = (torch.rand(1, 1, 2, 5, 6, dtype=torch.float64) * 0.8 - 0.4).requires_grad_()
    assert torch.autograd.gradcheck(lambda i, f: warp_flow(i, f)[0], (img, flow))
    hom = torch.tensor([[1.0, 0.02, 0.3], [-0.01, 1.0, 0.2], [0, 0, 1]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda i, h: warp_homography(i, h)[0], (img, hom))


def test_warp_op_and_input_mask():
    images = torch.rand(1, 3, 2, 8, 10)
    motion = torch.ones(1, 3, 1, 8, 10, dtype=torch.bool)
    motion[0, 0, 0, 4, 4] = False  # invalid source pixel of frame 0
    shifts = torch.tensor([[[1, 0], [0, 0], [0, 2]]])
    out, mask = warp(images, shifts, mask=motion)
    assert not mask[0, 0, 0, 4, 5]  # the invalid pixel moved with its frame
    assert int((~mask[0, 0]).sum()) == 8 + 1 and int((~mask[0, 2]).sum()) == 2 * 10
    op = Warp(transform="shifts", crop=False, fill=0.0)
    o2, m2 = op(images, shifts=shifts, mask=motion)
    assert torch.equal(o2, out) and torch.equal(m2, mask)
    assert op.get_config() == {"transform": "shifts", "crop": False, "fill": 0.0}
    o3, m3 = warp(images, homography=_translation(shifts, torch.float32), mask=motion, transform="homography")
    assert torch.equal(m3, mask) and torch.allclose(o3, out)


def test_bad_input_raises_typed_errors():
    images = torch.rand(1, 3, 2, 8, 10)
    with pytest.raises(DTypeError, match="integer"):
        apply_shifts(images, SHIFTS[:1].float())
    with pytest.raises(ShapeError, match=r"\(B, N, 2\)"):
        apply_shifts(images, SHIFTS)
    with pytest.raises(ShapeError):
        apply_shifts(images[0], SHIFTS[:1])
    with pytest.raises(ShapeError, match="homography"):
        warp_homography(images, torch.eye(2))
    with pytest.raises(ShapeError, match="flow"):
        warp_flow(images, torch.zeros(1, 3, 2, 8, 9))
    with pytest.raises(ConfigError, match="needs 'shifts'"):
        warp(images)
    with pytest.raises(ConfigError, match="transform"):
        Warp(transform="affine")
    with pytest.raises(DTypeError):
        common_valid_region(torch.ones(4, 4))


def test_inputs_not_modified():
    images = torch.rand(1, 3, 2, 8, 10)
    before = images.clone()
    apply_shifts(images, SHIFTS[:1], crop=True)
    warp_homography(images, _translation(SHIFTS[:1], torch.float32))
    warp_flow(images, torch.zeros(1, 3, 2, 8, 10))
    assert torch.equal(images, before)
