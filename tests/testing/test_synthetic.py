"""torchhdr.testing.synthetic: the documented image model, shifts convention, masks, coverage, determinism."""

from __future__ import annotations

import pytest
import torch

from tests.conftest import need
from torchhdr.calibration.response import apply_response
from torchhdr.core.errors import ConfigError, DTypeError, ExposureError, ShapeError
from torchhdr.testing import (
    WELL_EXPOSED,
    response_dorf,
    response_gamma,
    response_sigmoid,
    shift_frames,
    synthetic_stack,
    well_exposed,
)

SMALL = dict(height=24, width=32)


def _model(s, *, bits=None, clip=True):
    """Recompute the documented model from the returned ground truth (static scene, no shifts, no noise)."""
    x = s.scale.double().view(-1, 1, 1, 1, 1) * s.exposure.double()[:, :, None, None, None]
    x = x * s.radiance.double()[:, None]
    x = x.clamp(0, 1) if clip else x.clamp_min(0)
    z = s.forward_response.forward(x.clamp(0, 1))
    if bits is not None:
        q = 2**bits - 1
        z = torch.round(z * q) / q
    return z


def test_shapes_dtype_device(device, dtype):
    s = synthetic_stack(batch=2, frames=4, channels=3, generator=1, dtype=dtype, device=device, **SMALL)
    assert s.images.shape == (2, 4, 3, 24, 32)
    assert s.exposure.shape == (2, 4)
    assert s.radiance.shape == (2, 3, 24, 32)
    assert s.inverse_response.shape == (2, 3, 256)
    assert s.shifts.shape == (2, 4, 2) and s.shifts.dtype == torch.long
    assert s.masks.shape == (2, 4, 1, 24, 32) and s.masks.dtype == torch.bool
    assert s.reference == 2 and s.scale.shape == (2,)
    for t in (s.images, s.exposure, s.radiance, s.inverse_response, s.scale):
        assert t.dtype == dtype and t.device.type == device.type
    assert s.shifts.device.type == device.type and s.masks.device.type == device.type
    assert float(s.images.min()) >= 0 and float(s.images.max()) <= 1
    assert bool((s.radiance > 0).all()) and bool(torch.isfinite(s.radiance).all())
    assert set(s.as_sample()) == {"images", "exposure", "response", "shifts", "mask", "radiance"}


def test_default_exposures_and_reference():
    s = synthetic_stack(frames=4, **SMALL)
    assert s.exposure[0].tolist() == [2.0**-6, 2.0**-4, 2.0**-2, 1.0]  # short to long, 2 stops, longest 1
    assert s.reference == 2
    s = synthetic_stack(stops=1.0, **SMALL)
    assert s.exposure[0].tolist() == [0.25, 0.5, 1.0] and s.reference == 1
    s = synthetic_stack(exposures=[1 / 30, 1 / 8, 1 / 2, 2.0, 8.0], reference=-1, **SMALL)
    assert s.images.shape[1] == 5 and s.reference == 4
    torch.testing.assert_close(s.exposure[0], torch.tensor([1 / 30, 1 / 8, 1 / 2, 2.0, 8.0]))
    t = torch.tensor([[0.1, 0.4], [0.2, 1.6]])
    s = synthetic_stack(batch=2, exposures=t, **SMALL)
    torch.testing.assert_close(s.exposure, t)


def test_deterministic_given_generator():
    kw = dict(batch=2, noise=(0.01, 0.002), moving_objects=2, shifts=[[1, 2], [0, 0], [-3, 1]], **SMALL)
    a = synthetic_stack(generator=torch.Generator().manual_seed(5), **kw)
    b = synthetic_stack(generator=torch.Generator().manual_seed(5), **kw)
    c = synthetic_stack(generator=torch.Generator().manual_seed(6), **kw)
    for name in ("images", "radiance", "masks", "exposure", "inverse_response"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert not torch.equal(a.images, c.images) and not torch.equal(a.radiance, c.radiance)
    assert torch.equal(synthetic_stack(generator=5, **kw).images, a.images)  # int seed == Generator seed


def test_same_stack_on_every_device(device):
    a = synthetic_stack(generator=3, noise=(0.01, 0.001), moving_objects=1, bits=None, dtype=torch.float64, **SMALL)
    b = synthetic_stack(generator=3, noise=(0.01, 0.001), moving_objects=1, bits=None, dtype=torch.float64,
                        device=device, **SMALL)
    torch.testing.assert_close(b.images.cpu(), a.images, rtol=0, atol=1e-9)
    assert torch.equal(b.masks.cpu(), a.masks)


@pytest.mark.parametrize("response", ["gamma", "sigmoid", "linear"])
def test_images_follow_the_documented_model(response, device, dtype):
    s = synthetic_stack(batch=2, bits=None, response=response, generator=2, dtype=dtype, device=device, **SMALL)
    tol = 2e-6 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(s.images.double(), _model(s), rtol=0, atol=tol)
    # quantised: equal to the model quantised (a rare 1-level flip allowed for float32 ground truth round-off)
    s8 = synthetic_stack(batch=2, bits=8, response=response, generator=2, dtype=dtype, device=device, **SMALL)
    diff = (s8.images.double() - _model(s8, bits=8)).abs()
    assert float(diff.max()) <= 1 / 255 + 1e-9
    assert float((diff > 0.5 / 255).double().mean()) < (1e-3 if dtype == torch.float32 else 1e-12)
    assert torch.equal(torch.round(s8.images * 255) / 255, s8.images)


def test_inverse_response_recovers_radiance(dtype):
    # g(Z) / (scale * t) = radiance on well-exposed pixels (bits=None; fine LUT so interpolation error is small)
    s = synthetic_stack(batch=2, bits=None, levels=4096, response="sigmoid", generator=4, dtype=dtype, **SMALL)
    lin = apply_response(s.inverse_response, s.images)
    est = lin / (s.scale.view(-1, 1, 1, 1, 1) * s.exposure[:, :, None, None, None])
    ok = well_exposed(s.images).expand_as(est)
    rel = ((est - s.radiance[:, None]) / s.radiance[:, None]).abs()[ok]
    assert ok.float().mean() > 0.5 and float(rel.max()) < 5e-3, float(rel.max())
    # the LUT of the stack is the response's own inverse LUT, normalised g(1) = 1
    torch.testing.assert_close(s.inverse_response[0, 0], response_sigmoid().inverse_lut(4096, dtype=dtype))
    assert bool((s.inverse_response[..., -1] == 1).all())


def test_per_channel_responses():
    rs = [response_gamma(1.8), response_gamma(2.2), response_sigmoid()]
    s = synthetic_stack(response=rs, bits=None, generator=1, dtype=torch.float64, **SMALL)
    for c, r in enumerate(rs):
        torch.testing.assert_close(s.inverse_response[0, c], r.inverse_lut(256, dtype=torch.float64))
    torch.testing.assert_close(s.images, _model(s), rtol=0, atol=1e-12)


def test_dorf_curve_path(data_dir):
    path = need(data_dir / "crf" / "dorf" / "dorf_201_curves.npz")
    r = response_dorf(str(path), 77)
    s = synthetic_stack(response=r, bits=None, generator=7, dtype=torch.float64, **SMALL)
    torch.testing.assert_close(s.inverse_response[0, 1], r.inverse_lut(256, dtype=torch.float64))
    torch.testing.assert_close(s.images, _model(s), rtol=0, atol=1e-12)
    cover = well_exposed(synthetic_stack(response=r, generator=7, **SMALL).images).any(dim=1)
    assert bool(cover.all())


def test_noise_model_statistics():
    shot, read = 0.02, 0.002
    kw = dict(batch=2, bits=None, response="linear", height=64, width=96, dtype=torch.float64)
    clean = synthetic_stack(generator=11, **kw)
    noisy = synthetic_stack(generator=11, noise=(shot, read), **kw)
    torch.testing.assert_close(noisy.radiance, clean.radiance)  # noise is drawn after the scene
    x = clean.images  # linear response: images = X on unclipped pixels
    ok = (x > 0.01) & (x < 0.9)
    z = (noisy.images - x) / torch.sqrt(shot**2 * x + read**2)
    z = z[ok]
    assert z.numel() > 10000
    assert abs(float(z.mean())) < 0.03 and abs(float(z.std()) - 1.0) < 0.03, (float(z.mean()), float(z.std()))


def test_quantisation_bits():
    s = synthetic_stack(bits=16, generator=1, dtype=torch.float64, **SMALL)
    k = s.images * 65535
    assert torch.equal(k, torch.round(k))
    assert torch.unique(s.images).numel() > 1000


def test_clip_false_exceeds_one():
    s = synthetic_stack(clip=False, bits=None, response="linear", generator=1, dtype=torch.float64, **SMALL)
    x = s.scale.view(-1, 1, 1, 1, 1) * s.exposure[:, :, None, None, None] * s.radiance[:, None]
    assert float(s.images.max()) > 1.5
    torch.testing.assert_close(s.images, x)  # linear response continued above 1


def test_every_pixel_well_exposed_somewhere_with_defaults():
    for seed in range(4):
        s = synthetic_stack(batch=2, generator=seed)  # defaults: 64 x 96, 3 frames 2 stops apart, gamma, 8 bit
        we = well_exposed(s.images)  # (B, N, 1, H, W), in [0.05, 0.95] in every channel
        assert bool(we.any(dim=1).all()), f"seed {seed}: {int((~we.any(dim=1)).sum())} pixels never well exposed"
        frac = we.float().mean(dim=(2, 3, 4))  # (B, N)
        assert bool((frac > 0.3).all()) and bool((frac < 1.0).all()), frac
        low = (s.images < WELL_EXPOSED[0]).any(dim=2).float().mean(dim=(2, 3))
        high = (s.images > WELL_EXPOSED[1]).any(dim=2).float().mean(dim=(2, 3))
        assert bool((low[:, 0] > 0.01).all()), low  # the shortest frame is under-exposed in the shadows
        assert bool((high[:, -1] > 0.01).all()), high  # the longest frame saturates (light source, bright areas)
        assert bool((s.images[:, -1] == 1).all(dim=1).any()), "longest frame has no fully clipped pixel"
        dr = (s.radiance.amax(dim=(1, 2, 3)) / s.radiance.amin(dim=(1, 2, 3))).log2()
        assert bool((dr > 2.0 * 3).all()), dr  # wider than 2^(stops * N)


def test_shifts_convention_realigns_exactly():
    shifts = torch.tensor([[[3, -2], [0, 0], [-5, 4]], [[0, 1], [0, 0], [2, 2]]])
    kw = dict(batch=2, bits=None, generator=9, dtype=torch.float64, **SMALL)
    still = synthetic_stack(**kw)
    moved = synthetic_stack(shifts=shifts, **kw)
    assert torch.equal(moved.shifts, shifts)
    torch.testing.assert_close(moved.radiance, still.radiance, rtol=0, atol=1e-12)
    # documented formula: frame_n(x, y) = reference_view(x + dx, y + dy) (content moved by -shift)
    h, w = 24, 32
    for b in range(2):
        for n in range(3):
            dx, dy = shifts[b, n].tolist()
            ys, xs = slice(max(0, -dy), min(h, h - dy)), slice(max(0, -dx), min(w, w - dx))
            ys2, xs2 = slice(ys.start + dy, ys.stop + dy), slice(xs.start + dx, xs.stop + dx)
            torch.testing.assert_close(moved.images[b, n, :, ys, xs], still.images[b, n, :, ys2, xs2],
                                       rtol=0, atol=1e-12)
    # applying +shift (shift_frames) realigns every frame with the unshifted stack on the valid interior
    realigned, valid = shift_frames(moved.images, moved.shifts)
    v = valid.expand_as(realigned)
    assert v.float().mean() > 0.7
    torch.testing.assert_close(realigned[v], still.images[v], rtol=0, atol=1e-12)
    assert not torch.allclose(moved.images[:, 0], still.images[:, 0])  # the shift did move the content


def test_shift_frames_convention():
    im = torch.arange(12.0).reshape(1, 1, 1, 3, 4)
    out, valid = shift_frames(im, torch.tensor([[[1, 1]]]))
    # out(x, y) = im(x - 1, y - 1)
    assert out[0, 0, 0, 1:, 1:].tolist() == im[0, 0, 0, :2, :3].tolist()
    assert not bool(valid[0, 0, 0, 0].any()) and not bool(valid[0, 0, 0, :, 0].any())
    assert bool(valid[0, 0, 0, 1:, 1:].all())


def test_masks_cover_moving_objects():
    kw = dict(batch=2, frames=3, bits=None, generator=21, **SMALL)
    still = synthetic_stack(**kw)
    moving = synthetic_stack(moving_objects=2, **kw)
    ref = moving.reference
    diff = (moving.images != still.images).any(dim=2, keepdim=True)  # (B, N, 1, H, W): object pixels per frame
    expect_false = diff | diff[:, ref : ref + 1]
    assert not bool((moving.masks & expect_false).any()), "a moving-object pixel is marked static"
    assert bool((~moving.masks).any(dim=(2, 3, 4)).all())
    assert float((~moving.masks).float().mean()) < 0.6
    # masks differ between frames (objects move) and the ground truth shows the reference-frame objects
    assert not torch.equal(moving.masks[:, 0], moving.masks[:, -1])
    rdiff = (moving.radiance != still.radiance).any(dim=1, keepdim=True)
    assert bool(rdiff.any()) and not bool((rdiff & moving.masks[:, ref]).any())
    # the static part of the scene is untouched by the objects
    assert torch.equal(moving.images[moving.masks.expand_as(moving.images)],
                       still.images[moving.masks.expand_as(still.images)])


def test_object_scale_enlarges_objects_only():
    kw = {"batch": 2, "frames": 3, "bits": None, "generator": 21, "moving_objects": 2, "height": 48, "width": 64}
    base = synthetic_stack(**kw)
    same = synthetic_stack(object_scale=1.0, **kw)
    assert torch.equal(base.images, same.images) and torch.equal(base.masks, same.masks)  # default unchanged
    big = synthetic_stack(object_scale=2.0, **kw)
    still = synthetic_stack(**{**kw, "moving_objects": 0})
    # the static scene and the exposures are the same; the objects' reference-frame area grows (about 4x, less
    # where they leave the view or overlap)
    assert torch.equal(big.exposure, base.exposure) and torch.equal(big.scale, base.scale)
    occ_base = (base.radiance != still.radiance).any(dim=1).double().mean(dim=(1, 2))
    occ_big = (big.radiance != still.radiance).any(dim=1).double().mean(dim=(1, 2))
    assert bool((occ_big > 2.0 * occ_base).all()), (occ_base, occ_big)
    assert float((~big.masks).double().mean()) > float((~base.masks).double().mean())
    with pytest.raises(ConfigError, match="object_scale"):
        synthetic_stack(object_scale=0.0, **kw)


def test_masks_with_shifts_and_objects():
    shifts = torch.tensor([[[2, 1], [0, 0], [-3, -2]]])
    kw = dict(bits=None, generator=13, dtype=torch.float64, moving_objects=1, **SMALL)
    still = synthetic_stack(**{**kw, "moving_objects": 0}, shifts=shifts)
    moving = synthetic_stack(shifts=shifts, **kw)
    diff = (moving.images != still.images).any(dim=2, keepdim=True)
    # a pixel showing an object in frame n is masked in frame n's own grid
    assert not bool((moving.masks & diff).any())


def test_given_radiance():
    g = torch.Generator().manual_seed(0)
    rad = torch.rand(1, 3, 16, 16, generator=g) * 100 + 0.01
    copy = rad.clone()
    s = synthetic_stack(radiance=rad, height=16, width=16, bits=None, dtype=torch.float64)
    assert torch.equal(rad, copy)  # input not modified
    torch.testing.assert_close(s.radiance, rad.double())
    torch.testing.assert_close(s.images, _model(s), rtol=0, atol=1e-12)
    # automatic scale: the brightest pixel is just inside the well-exposed window of the shortest frame
    assert float(s.images[:, 0].max()) < WELL_EXPOSED[1] and float(s.images[:, -1].max()) == 1.0
    s2 = synthetic_stack(radiance=rad, height=16, width=16, bits=None, scale=0.5, dtype=torch.float64)
    assert s2.scale.tolist() == [0.5]
    torch.testing.assert_close(s2.images, _model(s2), rtol=0, atol=1e-12)
    # with shifts the given radiance is translated (zero outside the view)
    s3 = synthetic_stack(radiance=rad, height=16, width=16, bits=None, shifts=[[1, 0], [0, 0], [0, 0]],
                         response="linear", dtype=torch.float64, scale=1e-3)
    torch.testing.assert_close(s3.images[0, 0, :, :, :-1], (rad.double() * 1e-3 * s3.exposure[0, 0])[0, :, :, 1:])
    assert bool((s3.images[0, 0, :, :, -1] == 0).all())


def test_bad_arguments():
    with pytest.raises(ConfigError, match="bits"):
        synthetic_stack(bits=0, **SMALL)
    with pytest.raises(ConfigError, match="response"):
        synthetic_stack(response="cubic", **SMALL)
    with pytest.raises(ConfigError, match="noise"):
        synthetic_stack(noise=(-0.1, 0.0), **SMALL)
    with pytest.raises(ConfigError, match="noise"):
        synthetic_stack(noise=0.1, **SMALL)
    with pytest.raises(ConfigError, match="moving_objects"):
        synthetic_stack(radiance=torch.ones(1, 3, 24, 32), moving_objects=1, **SMALL)
    with pytest.raises(ShapeError, match="radiance"):
        synthetic_stack(radiance=torch.ones(1, 3, 8, 8), **SMALL)
    with pytest.raises(ConfigError, match="reference frame"):
        synthetic_stack(shifts=[[1, 0], [1, 0], [0, 0]], **SMALL)
    with pytest.raises(DTypeError, match="integer"):
        synthetic_stack(shifts=torch.zeros(1, 3, 2), **SMALL)
    with pytest.raises(ShapeError, match="shifts"):
        synthetic_stack(shifts=torch.zeros(1, 4, 2, dtype=torch.long), **SMALL)
    with pytest.raises(ExposureError, match="> 0"):
        synthetic_stack(exposures=[1.0, 0.0, 0.5], **SMALL)
    with pytest.raises(ConfigError, match="frames=3"):
        synthetic_stack(frames=3, exposures=[1.0, 0.5], **SMALL)
    with pytest.raises(ConfigError, match="reference"):
        synthetic_stack(reference=3, **SMALL)
    with pytest.raises(DTypeError, match="dtype"):
        synthetic_stack(dtype=torch.int32, **SMALL)
    with pytest.raises(ConfigError, match="height"):
        synthetic_stack(height=0)
