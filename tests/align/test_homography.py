"""align.homography: feature homographies on exposure-normalised frames, RANSAC, MTB fall-back (issue 4 item 2).

Ground truth: :func:`homography_stack` renders a larger procedural radiance (``synthetic_stack``), warps it into
every frame with a known homography (shift + rotation + scale about the image centre), then applies exposure, noise,
the camera response and 8-bit quantisation. Accuracy = corner error: mean distance of the 4 image corners mapped
by the estimated and the true homography. ``python tests/align/test_homography.py [trials]`` measures the issue-4
target (512x384, N = 3 and 5) and prints the numbers.
"""

from __future__ import annotations

import math
import sys
import time

import pytest
import torch

from torchhdr.align import mtb_shift, warp_homography
from torchhdr.align.homography import (
    AlignHomography,
    align_homography,
    detect_corners,
    estimate_homography,
    match_descriptors,
    ransac_homography,
)
from torchhdr.core.errors import ConfigError, DTypeError, ShapeError
from torchhdr.pipeline import build_op, get_op
from torchhdr.testing import synthetic_stack

H, W = 192, 256


def homography_stack(*, height=H, width=W, frames=3, stops=1.0, max_shift=8.0, max_angle=3.0, max_scale=0.02,
                     noise=(0.002, 0.001), generator=0, dtype=torch.float32, device="cpu"):
    """Stack ``(1, N, 3, H, W)`` of a static scene seen through known homographies ``(1, N, 3, 3)`` (reference ->
    frame n; reference = middle frame, identity). Rotation uniform in +-max_angle degrees, scale in
    1 +- max_scale, both about the image centre, plus a shift uniform in +-max_shift px."""
    g = torch.Generator().manual_seed(generator)
    ref = frames // 2
    half_diag = 0.5 * math.hypot(width, height)
    m = math.ceil(max_shift + half_diag * (math.radians(max_angle) + max_scale) * 1.2) + 4
    s0 = synthetic_stack(height=height + 2 * m, width=width + 2 * m, frames=frames, stops=stops, noise=None,
                         bits=None, generator=generator, dtype=torch.float64)
    c = torch.tensor([(width - 1) / 2, (height - 1) / 2], dtype=torch.float64)
    hs = []
    for i in range(frames):
        h = torch.eye(3, dtype=torch.float64)
        if i != ref:
            r = torch.rand(4, generator=g, dtype=torch.float64) * 2 - 1
            th, sc = math.radians(max_angle) * float(r[0]), 1 + max_scale * float(r[1])
            a = sc * torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=torch.float64)
            h[:2, :2] = a
            h[:2, 2] = c - a @ c + max_shift * r[2:]
        hs.append(h)
    hom = torch.stack(hs)[None]
    tm = torch.eye(3, dtype=torch.float64)
    tm[0, 2] = tm[1, 2] = m
    to_canvas = tm @ torch.linalg.inv(hom)  # frame n pixel -> canvas pixel of the scene point it sees
    rad = s0.radiance[:, None].expand(1, frames, *s0.radiance.shape[1:])
    rad = warp_homography(rad, to_canvas)[0][..., :height, :width]
    x = s0.scale.reshape(1, 1, 1, 1, 1) * s0.exposure[:, :, None, None, None] * rad
    if noise is not None:
        x = x + torch.sqrt(noise[0] ** 2 * x + noise[1] ** 2) * torch.randn(x.shape, generator=g, dtype=torch.float64)
    z = torch.round(s0.forward_response.forward(x.clamp(0, 1)) * 255) / 255
    return z.to(device, dtype), hom.to(device, dtype)


def corner_error(est: torch.Tensor, true: torch.Tensor, height: int = H, width: int = W) -> torch.Tensor:
    """Mean distance (px) of the 4 image corners mapped by ``est`` and ``true`` ``(..., 3, 3)`` -> ``(...)``."""
    c = torch.tensor([[0, 0, 1], [width - 1, 0, 1], [width - 1, height - 1, 1], [0, height - 1, 1]],
                     dtype=torch.float64, device=est.device).T

    def proj(h):
        q = h.to(torch.float64) @ c
        return q[..., :2, :] / q[..., 2:, :]

    return (proj(est) - proj(true.to(est.device))).norm(dim=-2).mean(-1)


def _others(n: int) -> list[int]:
    return [i for i in range(n) if i != n // 2]


# ------------------------------------------------------------------------------------------------- accuracy


def test_recovers_rotation_scale_shift(device, dtype):
    errs = []
    for seed in (1, 2):
        im, hom = homography_stack(generator=seed, stops=1.0 + seed % 2, dtype=dtype, device=device)
        est, q = estimate_homography(im)
        assert est.shape == (1, 3, 3, 3) and q.shape == (1, 3)
        assert est.dtype == dtype and est.device.type == device.type
        assert torch.equal(est[0, 1], torch.eye(3, dtype=dtype, device=device)) and float(q[0, 1]) == 1.0
        assert bool((q[0, _others(3)] > 0.5).all()), q
        errs += corner_error(est, hom)[0, _others(3)].tolist()
    errs = torch.tensor(errs)
    assert float(errs.median()) <= 0.5, errs
    assert float(errs.max()) <= 1.0, errs


@pytest.mark.parametrize("normalise", ["imf", "none"])
def test_gftt_detector_and_normalisations(normalise):
    im, hom = homography_stack(generator=21, height=128, width=192)
    est, q = estimate_homography(im, detector="gftt", normalise=normalise, max_features=500)
    assert bool((q[0, _others(3)] > 0.5).all()), q
    assert float(corner_error(est, hom, 128, 192)[0, _others(3)].max()) <= 0.5


def test_five_frames_two_stops_apart():
    im, hom = homography_stack(frames=5, stops=2.0, generator=3)
    for pairs in ("neighbour", "reference"):
        est, q = estimate_homography(im, pairs=pairs)
        e = corner_error(est, hom)[0, _others(5)]
        accepted = q[0, _others(5)] > 0
        assert int(accepted.sum()) >= 3, (pairs, q)
        assert float(e[accepted].median()) <= 0.5, (pairs, e)
        assert float(e[accepted].max()) <= 1.5, (pairs, e)


def test_integer_shifts_of_synthetic_stack():
    s = synthetic_stack(height=H, width=W, frames=3, stops=1.0, shifts=[[9, -4], [0, 0], [-6, 11]],
                        noise=(0.002, 0.001), generator=5)
    est, q = estimate_homography(s.images)
    true = torch.eye(3).repeat(1, 3, 1, 1)
    true[..., :2, 2] = -s.shifts.float()
    assert float(corner_error(est, true).max()) < 0.25
    assert bool((q > 0.8).all())


def test_identical_frames_give_identity():
    s = synthetic_stack(height=H, width=W, frames=1, generator=2)
    im = s.images.expand(1, 3, 3, H, W)
    est, q = estimate_homography(im)
    assert float(corner_error(est, torch.eye(3).expand(1, 3, 3, 3)).max()) < 0.05
    assert bool((q > 0.9).all())


# ------------------------------------------------------------------------------------------------- fall-back


@pytest.mark.parametrize("kind", ["constant", "gradient"])
def test_featureless_frame_falls_back_to_mtb(kind):
    im, hom = homography_stack(generator=4)
    bad = im.clone()
    if kind == "constant":
        bad[:, 0] = 0.4
    else:  # smooth gradient, 8-bit quantised
        ramp = torch.linspace(0.1, 0.8, W).expand(H, W)
        bad[:, 0] = torch.round(ramp * 255).div(255).expand(3, H, W)
    est, q = estimate_homography(bad)
    assert float(q[0, 0]) == 0.0, q  # says so
    assert float(q[0, 2]) > 0.5 and float(corner_error(est, hom)[0, 2]) < 1.0  # the good frame is unaffected
    shifts, _ = mtb_shift(bad)
    fb = torch.eye(3)
    fb[:2, 2] = -shifts[0, 0].float()
    assert torch.equal(est[0, 0], fb)  # exactly the MTB translation, not a garbage warp
    est_id, q_id = estimate_homography(bad, fallback="identity")
    assert torch.equal(est_id[0, 0], torch.eye(3)) and float(q_id[0, 0]) == 0.0


def test_unrelated_frame_falls_back():
    im, _ = homography_stack(generator=6, height=128, width=160)
    other, _ = homography_stack(generator=7, height=128, width=160)
    bad = im.clone()
    bad[:, 2] = other[:, 2]  # a different scene
    _, q = estimate_homography(bad, fallback="identity", max_features=400)
    assert float(q[0, 2]) == 0.0 and float(q[0, 0]) > 0.5


def test_chain_falls_back_behind_a_failed_link():
    im, _ = homography_stack(frames=5, generator=8, height=128, width=160)
    bad = im.clone()
    bad[:, 1] = 0.5  # frame 0 is matched with frame 1 (its neighbour towards the reference)
    kw = {"fallback": "identity", "max_features": 400, "ransac_iterations": 200}
    _, q = estimate_homography(bad, **kw)
    assert float(q[0, 1]) == 0.0 and float(q[0, 0]) == 0.0
    assert bool((q[0, 3:] > 0.5).all())
    _, q_ref = estimate_homography(bad, pairs="reference", **kw)
    assert float(q_ref[0, 1]) == 0.0 and float(q_ref[0, 0]) > 0.5


def test_single_frame_and_empty_batch():
    im, _ = homography_stack(frames=1, generator=1)
    est, q = estimate_homography(im)
    assert torch.equal(est, torch.eye(3).expand(1, 1, 3, 3)) and q.tolist() == [[1.0]]
    est0, q0 = estimate_homography(torch.zeros(0, 3, 3, 16, 16))
    assert est0.shape == (0, 3, 3, 3) and q0.shape == (0, 3)


# ------------------------------------------------------------------------------------------------- batching, module


def test_batched_equals_per_stack_and_deterministic():
    a, _ = homography_stack(generator=11, height=96, width=128)
    b, _ = homography_stack(generator=12, height=96, width=128)
    kw = {"max_features": 300, "ransac_iterations": 200}
    both, qb = estimate_homography(torch.cat([a, b]), **kw)
    ea, qa = estimate_homography(a, **kw)
    eb, qq = estimate_homography(b, **kw)
    torch.testing.assert_close(both, torch.cat([ea, eb]), rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(qb, torch.cat([qa, qq]))
    again, _ = estimate_homography(a, **kw)
    assert torch.equal(again, ea)


def test_mask_excludes_corners_and_still_aligns():
    im, hom = homography_stack(generator=13)
    bad = im.clone()
    noise = torch.rand(1, 3, 60, 80, generator=torch.Generator().manual_seed(0))
    bad[:, 0, :, 40:100, 60:140] = noise  # a "moving object" in frame 0
    mask = torch.ones(1, 3, 1, H, W, dtype=torch.bool)
    mask[:, 0, :, 30:110, 50:150] = False
    est, q = estimate_homography(bad, mask)
    assert float(corner_error(est, hom)[0, 0]) < 1.0 and float(q[0, 0]) > 0.5
    kp, ok = detect_corners(bad[:, 0].mean(1, keepdim=True), mask[:, 0], border=18)
    inside = (kp[..., 0] >= 50) & (kp[..., 0] < 150) & (kp[..., 1] >= 30) & (kp[..., 1] < 110)
    assert not bool((inside & ok).any())


def test_module_equals_function_and_registry():
    im, _ = homography_stack(generator=14, height=96, width=128)
    op = AlignHomography(max_features=300, ransac_iterations=100, pairs="reference")
    assert torch.equal(op(im), align_homography(im, **op.get_config()))
    assert torch.equal(op(im), estimate_homography(im, **op.get_config())[0])
    spec = get_op("align.homography")
    assert spec.inputs == ("images",) and spec.optional_inputs == ("mask",) and spec.outputs == ("homography",)
    assert build_op("align.homography", {"fallback": "identity"}).get_config()["fallback"] == "identity"


def test_input_not_modified():
    im, _ = homography_stack(generator=15, height=96, width=128)
    mask = torch.ones(1, 3, 1, 96, 128, dtype=torch.bool)
    im0, m0 = im.clone(), mask.clone()
    estimate_homography(im, mask, max_features=200, ransac_iterations=50)
    assert torch.equal(im, im0) and torch.equal(mask, m0)


def test_bad_input_raises_typed_errors():
    im = torch.rand(1, 3, 3, 64, 64)
    with pytest.raises(ShapeError, match=r"\(B, N, C, H, W\)"):
        estimate_homography(im[0])
    with pytest.raises(DTypeError, match="floating"):
        estimate_homography((im * 255).to(torch.int16))  # uint8 codes are taken; other integer stacks are not
    with pytest.raises(DTypeError, match="bool"):
        estimate_homography(im, torch.ones(1, 3, 1, 64, 64))
    with pytest.raises(ShapeError, match=r"\(B, N, 1, H, W\)"):
        estimate_homography(im, torch.ones(1, 3, 3, 64, 64, dtype=torch.bool))
    for bad in ({"fallback": "none"}, {"max_features": 2}, {"ratio": 0.0}, {"pairs": "all"},
                {"normalise": "mtb"}, {"reference": 3}, {"generator": -1}, {"max_corner_error": 0}):
        with pytest.raises(ConfigError):
            estimate_homography(im, **bad)
        if "reference" not in bad:
            with pytest.raises(ConfigError):
                AlignHomography(**bad)


# ------------------------------------------------------------------------------------------------- sub-steps


def test_ransac_recovers_exact_homography_with_outliers():
    g = torch.Generator().manual_seed(3)
    src = torch.rand(2, 80, 2, generator=g, dtype=torch.float64) * torch.tensor([300.0, 200.0])
    true = torch.tensor([[[1.02, 0.03, 5.0], [-0.03, 0.98, -3.0], [2e-5, -1e-5, 1.0]],
                         [[0.99, -0.05, -8.0], [0.05, 0.99, 4.0], [0.0, 3e-5, 1.0]]], dtype=torch.float64)
    q = src @ true[:, :2, :2].transpose(1, 2) + true[:, None, :2, 2]
    dst = q / (src @ true[:, 2:, :2].transpose(1, 2) + true[:, None, 2:, 2])
    dst[:, :30] += torch.rand(2, 30, 2, generator=g, dtype=torch.float64) * 80 + 5  # 37.5 % outliers
    valid = torch.ones(2, 80, dtype=torch.bool)
    valid[1, -5:] = False
    h, inl = ransac_homography(src, dst, valid, iterations=200, generator=1)
    torch.testing.assert_close(h, true, rtol=1e-6, atol=1e-8)
    assert inl[:, :30].sum() == 0 and inl[0, 30:].all() and inl[1, 30:75].all() and not inl[1, 75:].any()
    h2, _ = ransac_homography(src, dst, valid, iterations=200, generator=torch.Generator().manual_seed(1))
    assert torch.equal(h, h2)
    h3, inl3 = ransac_homography(src[:, :3], dst[:, :3], valid[:, :3])  # too few matches: identity, no inliers
    assert torch.equal(h3, torch.eye(3, dtype=torch.float64).expand(2, 3, 3)) and not inl3.any()


def test_match_descriptors_mutual_and_ratio():
    d_ref = torch.eye(6)[None]
    d = torch.eye(6)[None].clone()
    d[0, 5] = (d_ref[0, 4] + d_ref[0, 5]) / 2  # ambiguous: fails the ratio test
    ok = torch.ones(1, 6, dtype=torch.bool)
    idx, m = match_descriptors(d, ok, d_ref, ok, ratio=0.8)
    assert idx[0, :5].tolist() == [0, 1, 2, 3, 4] and m[0].tolist() == [True] * 5 + [False]
    ok_ref = ok.clone()
    ok_ref[0, 2] = False  # an invalid reference slot is never matched
    _, m2 = match_descriptors(d, ok, d_ref, ok_ref, ratio=0.8)
    assert not bool(m2[0, 2])


def test_flat_image_has_no_corners():
    _, ok = detect_corners(torch.full((2, 1, 64, 64), 0.3))
    assert not bool(ok.any())


# ------------------------------------------------------------------------------------------------- measurement


def measure(trials: int = 30, height: int = 384, width: int = 512) -> None:
    """Issue-4 target: shift (+-16 px) + rotation (+-3 deg) + scale (+-2 %), exposures 1 or 2 stops apart."""
    torch.set_num_threads(1)
    for n in (3, 5):
        errs, acc, fell, times = [], [], 0, []
        for t in range(trials):
            im, hom = homography_stack(height=height, width=width, frames=n, stops=1.0 + (t % 2), max_shift=16.0,
                                       generator=1000 + t)
            t0 = time.perf_counter()
            est, q = estimate_homography(im)
            times.append(time.perf_counter() - t0)
            e = corner_error(est, hom, height, width)[0, _others(n)]
            ok = q[0, _others(n)] > 0
            errs += e.tolist()
            acc += e[ok].tolist()
            fell += int((~ok).sum())
        e, a = torch.tensor(errs), torch.tensor(acc)
        print(f"{width}x{height} N={n}, {trials} stacks: corner error median {e.median():.3f} px, mean {e.mean():.3f}, "
              f"p90 {e.quantile(0.9):.3f}, max {e.max():.3f}; fall-backs (quality 0) {fell}/{len(errs)}; accepted "
              f"fits: max {a.max():.3f}; {1000 * sum(times) / len(times):.0f} ms/stack (1 thread)")


if __name__ == "__main__":
    measure(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
