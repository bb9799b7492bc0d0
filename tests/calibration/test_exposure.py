"""Tests of torchhdr.calibration.exposure (exposure ratios without EXIF) against synthetic ground truth."""

from __future__ import annotations

import pytest
import torch

from torchhdr.calibration.exposure import estimate_exposure_ratios, imf_log_ratios
from torchhdr.core.errors import ConfigError, ShapeError, ValueRangeError
from torchhdr.testing import synthetic_stack


def _stack(
    response="gamma",
    *,
    batch=2,
    frames=3,
    dtype=torch.float64,
    device="cpu",
    exposures=None,
    seed=0,
):
    s = synthetic_stack(
        batch=batch,
        frames=frames,
        height=48,
        width=64,
        response=response,
        exposures=exposures,
        generator=seed,
        dtype=dtype,
        device=device,
    )
    true = (s.exposure / s.exposure[:, s.reference : s.reference + 1]).to(torch.float64)
    return s, true


def _shuffle(images: torch.Tensor, seed: int = 1) -> torch.Tensor:
    """Random permutation of the pixel positions, independently per stack and frame (same for the channels)."""
    b, n, c, h, w = images.shape
    g = torch.Generator().manual_seed(seed)
    perm = torch.stack([torch.randperm(h * w, generator=g) for _ in range(b * n)]).to(
        images.device
    )
    perm = perm.reshape(b, n, 1, h * w).expand(b, n, c, h * w)
    return torch.gather(images.flatten(-2), -1, perm).reshape(images.shape)


def _rel_err(r: torch.Tensor, true: torch.Tensor) -> float:
    return float((r.to(torch.float64).cpu() / true.cpu() - 1).abs().max())


@pytest.mark.parametrize("response", ["gamma", "sigmoid"])
def test_true_response_recovers_ratios(response, device, dtype):
    s, true = _stack(response, dtype=dtype, device=device)
    r = estimate_exposure_ratios(s.images, s.inverse_response)
    assert r.shape == (2, 3) and r.dtype == dtype and r.device.type == device.type
    assert _rel_err(r, true) < 0.02  # measured: 7e-4 (gamma), 4e-4 (sigmoid)
    assert bool((r[:, s.reference] == 1).all())  # reference exactly 1


def test_shuffled_pixels_need_no_correspondence(device, dtype):
    s, true = _stack("gamma", dtype=dtype, device=device)
    shuffled = _shuffle(s.images)
    assert not torch.equal(shuffled, s.images)
    r = estimate_exposure_ratios(shuffled, s.inverse_response)
    assert (
        _rel_err(r, true) < 0.02
    )  # histogram IMFs ignore positions: same as unshuffled
    torch.testing.assert_close(
        r, estimate_exposure_ratios(s.images, s.inverse_response)
    )


def test_five_frames_unsorted_other_reference_shared_response():
    times = [1.0, 0.125, 0.5, 2.0, 0.25]  # capture order not sorted, 1-stop steps
    s, _ = _stack("gamma", batch=1, frames=5, exposures=times)
    true = torch.tensor(times, dtype=torch.float64) / times[3]
    lut = s.inverse_response[0]  # (C, L): broadcast over the batch
    r = estimate_exposure_ratios(s.images, lut, reference=-2)
    assert float(r[0, 3]) == 1.0
    assert _rel_err(r[0], true) < 0.02


def test_batched_equals_per_stack():
    s, _ = _stack("sigmoid", batch=3, seed=3)
    r = estimate_exposure_ratios(s.images, s.inverse_response)
    for i in range(3):
        ri = estimate_exposure_ratios(
            s.images[i : i + 1], s.inverse_response[i : i + 1]
        )
        torch.testing.assert_close(r[i : i + 1], ri, rtol=1e-12, atol=0)
    r0 = estimate_exposure_ratios(s.images)
    for i in range(3):
        torch.testing.assert_close(
            r0[i : i + 1],
            estimate_exposure_ratios(s.images[i : i + 1]),
            rtol=1e-9,
            atol=0,
        )


def test_per_channel_log_ratios_agree():
    s, true = _stack("gamma", batch=1)
    lr, w = imf_log_ratios(s.images, s.inverse_response)
    assert lr.shape == w.shape == (1, 3, 3)
    assert bool((w > 0).all())
    # every channel alone gives the ratio within 2%
    err = (lr.exp() / true.unsqueeze(-1) - 1).abs().max()
    assert float(err) < 0.02


def test_no_response_linear_camera():
    s, true = _stack("linear", dtype=torch.float32)
    r = estimate_exposure_ratios(s.images)
    assert float(r[0, s.reference]) == 1.0
    assert _rel_err(r, true) < 0.01  # measured 9e-4


def test_no_response_gamma_exponential_ambiguity():
    """Gamma 2.2 without a response: (g, R) and (g^k, R^k) fit the data exactly, so the answer follows the prior.

    Measured: default linear start -> log r / log t = 0.455 (= 1 / 2.2: ratios 0.53 and 1.88 for 0.25 and 4);
    init_gamma = 2.2 -> within 1.1%. Only these honest properties are asserted.
    """
    s, true = _stack("gamma", dtype=torch.float32)
    r = estimate_exposure_ratios(s.images)
    off = [0, 2]
    power = r.to(torch.float64)[:, off].log() / true[:, off].log()
    torch.testing.assert_close(
        power, torch.full_like(power, 1 / 2.2), rtol=0.03, atol=0
    )
    r22 = estimate_exposure_ratios(s.images, init_gamma=2.2)
    assert _rel_err(r22, true) < 0.02


def test_no_response_sigmoid_order_and_tolerance():
    s, true = _stack("sigmoid", dtype=torch.float32)
    r = estimate_exposure_ratios(s.images)
    assert bool((r.diff(dim=1) > 0).all())  # order of the exposures is right
    assert (
        _rel_err(r, true) < 0.3
    )  # measured 0.225: the ambiguity is only partly resolved by the cubic


def test_inputs_not_modified():
    s, _ = _stack("gamma", batch=1)
    images, lut = s.images.clone(), s.inverse_response.clone()
    estimate_exposure_ratios(s.images, s.inverse_response)
    estimate_exposure_ratios(s.images)
    assert torch.equal(images, s.images) and torch.equal(lut, s.inverse_response)


def test_bad_input():
    s, _ = _stack("gamma", batch=1)
    with pytest.raises(ShapeError, match="N >= 2"):
        estimate_exposure_ratios(s.images[:, :1], s.inverse_response)
    bad = s.images.clone()
    bad[0, 1, 0, 3, 3] = float("nan")
    with pytest.raises(ValueRangeError):
        estimate_exposure_ratios(bad, s.inverse_response)
    white = s.images.clone()
    white[:, 0] = 1.0  # frame 0 all saturated: nothing to compare with the reference
    with pytest.raises(ValueRangeError, match=r"no usable overlap.*\(0, 0\)"):
        estimate_exposure_ratios(white, s.inverse_response)
    with pytest.raises(ValueRangeError, match="no usable overlap"):
        estimate_exposure_ratios(white)
    with pytest.raises(ShapeError, match="response"):
        estimate_exposure_ratios(s.images, s.inverse_response[:, :2, :].repeat(2, 1, 1))
    with pytest.raises(ConfigError, match="low < high"):
        estimate_exposure_ratios(s.images, s.inverse_response, low=0.9, high=0.1)
    with pytest.raises(ConfigError, match="reference"):
        estimate_exposure_ratios(s.images, s.inverse_response, reference=3)
    with pytest.raises(ConfigError, match="init_gamma"):
        estimate_exposure_ratios(s.images, init_gamma=0.0)
    with pytest.raises(ConfigError, match="order"):
        estimate_exposure_ratios(s.images, order=0)


def test_real_frobisher_with_calibrated_response(frobisher_u8, frobisher_times):
    """Real JPEG stack (EXIF 1/8, 1, 8 s): a Debevec response calibrated once recovers the times from the
    histograms alone, also with the pixels shuffled (measured 0.1253, 1, 8.018: 0.3%). Without a response the
    answer is the ambiguous self-calibration (measured 0.22, 1, 4.50): only the order of the frames is asserted."""
    from torchhdr.calibration.debevec import calibrate_debevec

    x = (
        torch.from_numpy(frobisher_u8)
        .permute(0, 3, 1, 2)
        .to(torch.float32)
        .div(255)
        .unsqueeze(0)
    )
    t = torch.from_numpy(frobisher_times).to(torch.float32).unsqueeze(0)
    lut = calibrate_debevec(x, t)
    true = (t / t[:, 1:2]).to(torch.float64)
    r = estimate_exposure_ratios(x, lut)
    assert _rel_err(r, true) < 0.02
    assert _rel_err(estimate_exposure_ratios(_shuffle(x), lut), true) < 0.02
    r0 = estimate_exposure_ratios(x)
    assert bool((r0.diff(dim=1) > 0).all())
