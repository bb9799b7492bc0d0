"""align.mtb_rotation: MTB alignment with a small rotation (Ward 2003; Grosch 2006 / Jacobs et al. 2008).

Rotated stacks: a larger synthetic stack is rendered (continuous scene, no noise quantisation yet), every frame is
warped with its ground-truth transform (rotation about the centre of the crop + integer shift, ``warp_homography``,
bilinear), cropped to 256x192 (no border pixels) and quantised to 8 bits. Accuracy over 20 random cases at
512x384 is reported by the helper that wrote this module (issue 4, item 1).
"""

from __future__ import annotations

import math

import pytest
import torch

from torchhdr.align import (
    AlignMTBRotation,
    align_mtb,
    align_mtb_rotation,
    apply_shifts,
    mtb_bitmaps,
    mtb_rotation,
    rotation_homography,
    warp,
    warp_homography,
)
from torchhdr.core.errors import ConfigError, DTypeError, ShapeError, ValueRangeError
from torchhdr.metrics import psnr_mu
from torchhdr.pipeline import Pipeline, build_op, load_config
from torchhdr.testing import synthetic_stack


def _rotated(seed: int, n: int = 3, h: int = 192, w: int = 256, amp: int = 16, max_deg: float = 3.0,
             stops: float = 1.0, batch: int = 1, truth: bool = False):
    """(images (B, N, 3, H, W) float32, true homography (B, N, 3, 3) float64, params (B, N, 3) float64)
    [+ (radiance of the reference view (B, 3, H, W), exposure (B, N)) with ``truth``]."""
    g = torch.Generator().manual_seed(seed)
    ref = n // 2
    shifts = torch.randint(-amp, amp + 1, (batch, n, 2), generator=g).double()
    angles = (torch.rand(batch, n, generator=g, dtype=torch.float64) * 2 - 1) * max_deg
    shifts[:, ref], angles[:, ref] = 0.0, 0.0
    params = torch.cat([shifts, angles[..., None]], dim=-1)
    hom = rotation_homography(params, h, w)  # reference pixel -> frame pixel
    m = amp + math.ceil(math.radians(max_deg) * math.hypot(h, w) / 2) + 4  # margin: no pixel from outside
    big = synthetic_stack(batch=batch, height=h + 2 * m, width=w + 2 * m, frames=n, stops=stops,
                          noise=(0.002, 0.001), bits=None, generator=seed, dtype=torch.float64)
    t = torch.eye(3, dtype=torch.float64)
    t[:2, 2] = m
    # frame n of the crop: frame_n(q) = reference(H^-1 q); on the large canvas: T H^-1 T^-1
    warped, mask = warp_homography(big.images, t @ torch.linalg.inv(hom) @ torch.linalg.inv(t))
    assert bool(mask[..., m : m + h, m : m + w].all())
    images = (warped[..., m : m + h, m : m + w] * 255).round() / 255
    if truth:
        return images.float(), hom, params, (big.radiance[..., m : m + h, m : m + w].float(), big.exposure.float())
    return images.float(), hom, params


def _corner_error(hom: torch.Tensor, true: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Largest distance (pixels) between the images of the four frame corners under the two homographies."""
    pts = torch.tensor([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], dtype=torch.float64).T
    a, b = hom.double().cpu() @ pts, true.double() @ pts
    return (a[..., :2, :] / a[..., 2:, :] - b[..., :2, :] / b[..., 2:, :]).norm(dim=-2).amax(dim=-1)


@pytest.mark.parametrize("seed", [0, 1])
def test_recovers_rotation_and_shift(seed, device, dtype):
    images, true, params = _rotated(seed)
    hom, est = mtb_rotation(images.to(device, dtype))
    assert hom.shape == (1, 3, 3, 3) and est.shape == (1, 3, 3)
    assert hom.dtype == dtype and est.dtype == dtype and hom.device.type == device.type
    est = est.cpu().double()
    assert (est[..., 2] - params[..., 2]).abs().max() <= 0.15  # degrees
    assert _corner_error(hom, true, 192, 256).max() <= 1.0
    assert torch.equal(est[..., :2], params[..., :2])  # integer shifts exactly
    assert torch.allclose(hom.cpu().double(), rotation_homography(est, 192, 256), atol=1e-5)


def test_small_frames_large_search_range():
    # 160x120 with max_shift 48: the coarse search takes translations first, then angles around the best ones
    for seed in (0, 1):
        images, true, params = _rotated(seed, h=120, w=160)
        hom, est = mtb_rotation(images)
        assert (est[..., 2].double() - params[..., 2]).abs().max() <= 0.25  # measured <= 0.22 over 10 stacks
        assert _corner_error(hom, true, 120, 160).max() <= 1.0


def test_neighbour_chain_on_five_frames():
    images, true, params = _rotated(2, n=5)
    hom, est = mtb_rotation(images)
    assert (est[..., 2].double() - params[..., 2]).abs().max() <= 0.2
    assert _corner_error(hom, true, 192, 256).max() <= 1.0
    # every frame against the reference (no chain): same accuracy on 1-stop neighbours
    hom_r = align_mtb_rotation(images[:, 1:4], pairs="reference")
    assert _corner_error(hom_r, true[:, 1:4], 192, 256).max() <= 1.0


def test_warped_frames_match_the_reference():
    images, true, params = _rotated(3)

    def agreement(hom):  # bitmap agreement of frames 0 and 2 with the reference over the common valid crop
        out, mask = warp(images, homography=hom.to(images.dtype), transform="homography", crop=True)
        assert bool(mask.all())
        tb, _ = mtb_bitmaps(out)
        return torch.stack([(tb[0, i, 0] == tb[0, 1, 0]).float().mean() for i in (0, 2)])

    est = agreement(align_mtb_rotation(images))
    assert (est > 0.98).all()  # measured 0.988, 0.990
    assert (est >= agreement(true) - 0.002).all()  # as good as the ground truth
    off = params.clone()
    off[..., 2] += torch.tensor([0.5, 0.0, -0.5], dtype=torch.float64)
    assert (est > agreement(rotation_homography(off, 192, 256))).all()  # 0.5 degree off: about 0.98
    off[..., 2] = 0.0
    assert (est > agreement(rotation_homography(off, 192, 256)) + 0.005).all()  # translation only


def test_pipeline_with_rotation_beats_translation_only():
    images, _, _, (radiance, exposure) = _rotated(8, stops=2.0, truth=True)
    cfg = load_config("merge_debevec_aligned")
    cfg["steps"][0] = {"op": "align.mtb_rotation", "args": {"max_angle": 4.0}}
    cfg["steps"][1] = {"op": "align.warp", "args": {"transform": "homography"}}
    rotated = Pipeline.from_config(cfg)
    out = rotated({"images": images, "exposure": exposure}, return_all=True)
    assert out["homography"].shape == (1, 3, 3, 3) and bool(out["mask"].float().mean() > 0.9)
    shifted = Pipeline.from_config("merge_debevec_aligned")({"images": images, "exposure": exposure})
    p_rot = float(psnr_mu(out["radiance"], radiance).mean())
    p_sh = float(psnr_mu(shifted["radiance"], radiance).mean())
    assert p_rot > p_sh + 3.0, (p_rot, p_sh)


def test_translation_only_gives_align_mtb_shifts_and_no_rotation():
    g = torch.Generator().manual_seed(7)
    sh = torch.randint(-12, 13, (1, 3, 2), generator=g)
    sh[:, 1] = 0
    s = synthetic_stack(height=144, width=192, frames=3, stops=1.0, shifts=sh, noise=(0.002, 0.001), generator=7)
    _, est = mtb_rotation(s.images)
    assert torch.equal(est[..., :2].round().long(), s.shifts)
    assert torch.equal(est[..., :2].round().long(), align_mtb(s.images))
    assert est[..., 2].abs().max() <= 0.1
    _, est0 = mtb_rotation(s.images, max_angle=0.0)  # rotations within +-max_angle: none
    assert not est0[..., 2].any() and torch.equal(est0[..., :2].long(), s.shifts)


def test_identical_frames_give_the_identity(generator):
    smooth = synthetic_stack(height=96, width=128, frames=1, generator=3).images
    for frame in (torch.rand(1, 1, 3, 96, 128, generator=generator), smooth):
        images = frame.expand(2, 3, 3, 96, 128)
        hom, est = mtb_rotation(images)
        assert not est.any()
        assert torch.equal(hom, torch.eye(3).expand(2, 3, 3, 3))


def test_single_frame_and_empty_batch():
    hom, est = mtb_rotation(torch.rand(2, 1, 3, 16, 16))
    assert torch.equal(hom, torch.eye(3).expand(2, 1, 3, 3)) and not est.any()
    hom, est = mtb_rotation(torch.rand(0, 3, 3, 16, 16))
    assert hom.shape == (0, 3, 3, 3) and est.shape == (0, 3, 3)


def test_batched_equals_per_stack():
    images, _, _ = _rotated(4, h=96, w=128, amp=8, batch=3)
    both = mtb_rotation(images, max_shift=16)
    each = [mtb_rotation(images[i : i + 1], max_shift=16) for i in range(3)]
    assert torch.equal(both[0], torch.cat([e[0] for e in each]))
    assert torch.equal(both[1], torch.cat([e[1] for e in each]))


def test_rotation_homography_convention():
    params = torch.tensor([[3.0, -2.0, 0.0], [0.0, 0.0, 2.5]], dtype=torch.float64)
    hom = rotation_homography(params, 31, 41)
    assert torch.equal(hom[0], torch.tensor([[1.0, 0, -3], [0, 1, 2], [0, 0, 1]], dtype=torch.float64))
    centre = torch.tensor([20.0, 15.0, 1.0], dtype=torch.float64)
    assert torch.allclose(hom[1] @ centre, centre)  # rotation about the image centre
    assert torch.allclose(torch.linalg.det(hom[1, :2, :2]), torch.tensor(1.0, dtype=torch.float64))
    # angle 0: the same warp as apply_shifts by (dx, dy)
    x = torch.rand(1, 1, 1, 31, 41)
    out, _ = warp_homography(x, hom[0].float())
    assert torch.equal(out, apply_shifts(x, torch.tensor([[[3, -2]]]))[0])
    with pytest.raises(ShapeError, match="dx, dy, angle"):
        rotation_homography(torch.zeros(2, 2), 4, 4)


def test_module_equals_function_and_config():
    images, _, _ = _rotated(5, h=96, w=128, amp=8)
    op = AlignMTBRotation(max_angle=2.0, candidates=2)
    assert torch.equal(op(images), align_mtb_rotation(images, max_angle=2.0, candidates=2))
    assert torch.equal(build_op("align.mtb_rotation", {"max_angle": 2.0, "candidates": 2})(images), op(images))
    cfg = op.get_config()
    assert cfg["max_angle"] == 2.0 and cfg["pairs"] == "neighbour" and "max_angle=2.0" in repr(op)


def test_input_not_modified():
    images, _, _ = _rotated(6, h=64, w=96, amp=4)
    before = images.clone()
    mtb_rotation(images)
    assert torch.equal(images, before)


def test_bad_input_raises_typed_errors():
    x = torch.rand(1, 3, 3, 32, 32)
    with pytest.raises(ShapeError, match="B, N, C, H, W"):
        mtb_rotation(x[0])
    with pytest.raises(DTypeError):
        mtb_rotation((x * 255).to(torch.int16))  # uint8 codes are taken; other integer stacks are not
    with pytest.raises(ValueRangeError):
        mtb_rotation(x + 1.0)
    with pytest.raises(ConfigError, match="max_angle"):
        mtb_rotation(x, max_angle=90.0)
    with pytest.raises(ConfigError, match="angle_step"):
        mtb_rotation(x, angle_step=0.0)
    with pytest.raises(ConfigError, match="reference"):
        mtb_rotation(x, reference=3)
    with pytest.raises(ConfigError, match="pairs"):
        AlignMTBRotation(pairs="all")
    with pytest.raises(ConfigError, match="min_angle_step"):
        AlignMTBRotation(min_angle_step=-1.0)
    with pytest.raises(ConfigError, match="reference"):
        AlignMTBRotation(reference=1.5)


def _measure(cases: int = 20, h: int = 384, w: int = 512, n: int = 3, stops: float = 1.0) -> None:
    """Accuracy and run time over random rotated stacks (``python -m tests.align.test_mtb_rotation``)."""
    import time

    ang, cor, exact, t_rot, t_mtb = [], [], 0, [], []
    for seed in range(cases):
        images, true, params = _rotated(seed, n=n, h=h, w=w, stops=stops)
        t0 = time.perf_counter()
        hom, est = mtb_rotation(images)
        t1 = time.perf_counter()
        align_mtb(images)
        t_rot.append(t1 - t0)
        t_mtb.append(time.perf_counter() - t1)
        others = [i for i in range(n) if i != n // 2]
        ang += (est[0, others, 2].double() - params[0, others, 2]).abs().tolist()
        cor += _corner_error(hom[0, others], true[0, others], h, w).tolist()
        exact += int(torch.equal(est[..., :2].double(), params[..., :2]))
    a, c = torch.tensor(ang), torch.tensor(cor)
    tr, tm = float(torch.tensor(t_rot).median()), float(torch.tensor(t_mtb).median())
    print(f"{w}x{h} N={n} stops={stops}, {len(a)} frames: angle error mean {a.mean():.3f} median {a.median():.3f} "
          f"max {a.max():.3f} deg; corner error mean {c.mean():.2f} median {c.median():.2f} max {c.max():.2f} px "
          f"(> 1 px: {int((c > 1).sum())}); stacks with exact shifts {exact}/{cases}; median time "
          f"mtb_rotation {tr * 1e3:.0f} ms, align_mtb {tm * 1e3:.0f} ms ({tr / tm:.1f}x)")


if __name__ == "__main__":
    torch.set_num_threads(1)
    _measure()
    _measure(stops=2.0)
    _measure(n=5)
    _measure(h=192, w=256)
    _measure(h=192, w=256, n=5, stops=2.0)
