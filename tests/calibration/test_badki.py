"""Tests of torchhdr.calibration.badki (Badki et al. 2015: IMF observation matrices + rank minimisation)."""

from __future__ import annotations

import inspect

import pytest
import torch

from torchhdr.calibration import calibrate_debevec, calibrate_lee
from torchhdr.calibration.badki import (
    CalibrateBadki,
    badki_observations,
    calibrate_badki,
)
from torchhdr.core.errors import ConfigError, ExposureError, ShapeError, ValueRangeError
from torchhdr.metrics import inverse_crf_rmse
from torchhdr.pipeline import build_op, get_op
from torchhdr.testing import response_dorf, synthetic_stack

from ..conftest import need
from .test_rank import EXPOSURES, loguniform_stacks


@pytest.fixture(scope="module")
def dorf_curves(data_dir):
    path = need(data_dir / "crf" / "dorf" / "dorf_201_curves.npz")
    return [response_dorf(str(path), i) for i in range(3, 201, 25)]  # 8 real curves


def dynamic_stacks(curves, noise: float, *, size: int = 64, seed: int = 0, fraction: float = 0.3):
    """Static protocol plus a bright textured object that covers ``fraction`` of the pixels in the middle frame only
    (the scene content, hence the histograms, of that frame differ from the others)."""
    g = torch.Generator().manual_seed(seed)
    b = len(curves)
    e = torch.exp2(-7.0 + 8.0 * torch.rand(b, 1, 1, size, size, generator=g, dtype=torch.float64))
    e = e.expand(b, 5, 1, size, size).clone()
    side = round(size * fraction ** 0.5)
    obj = torch.exp2(-1.5 + 0.8 * torch.rand(b, 1, side, side, generator=g, dtype=torch.float64))
    e[:, 2, :, :side, :side] = obj  # object present in frame 2 only
    t = torch.tensor(EXPOSURES, dtype=torch.float64).view(1, -1, 1, 1, 1)
    x = (e * t).clamp(0.0, 1.0)
    z = torch.stack([curves[i](x[i]) for i in range(b)])
    if noise > 0:
        z = z + noise * torch.randn(z.shape, generator=g, dtype=torch.float64)
    z = (z * 255.0).round().clamp(0.0, 255.0) / 255.0
    truth = torch.stack([cv.inverse_lut(256) for cv in curves]).reshape(b, 1, 256).double()
    return z.float(), torch.tensor(EXPOSURES).expand(b, 5), truth


def test_observation_matrices_follow_the_imfs():
    n_lev = 11
    z = torch.linspace(0, 1, n_lev, dtype=torch.float64)
    fwd = (2 * z).clamp(max=1).expand(1, 2, n_lev)  # frame j -> j + 1 doubles the value (linear camera)
    inv = (z / 2).expand(1, 2, n_lev)
    present = torch.ones(1, 3, n_lev, dtype=torch.bool)
    obs, w = badki_observations(fwd, inv, present, group_size=2, low=0.05, high=0.95)
    assert obs.shape == (1, 4, n_lev, 2) and w.shape == (1, 4, n_lev)
    # forward matrix of group 0: rows (z, 2z) valid for 0.05 <= z and 2z <= 0.95
    fw = obs[0, 0]
    torch.testing.assert_close(fw[:, 1], (2 * z).clamp(max=1))
    assert w[0, 0].tolist() == [float(0.05 <= v <= 0.475) for v in z.tolist()]
    # inverse matrix: columns in ascending exposure (z / 2, z)
    torch.testing.assert_close(obs[0, 1, :, 1], z)
    torch.testing.assert_close(obs[0, 1, :, 0], z / 2)


@pytest.mark.parametrize("imf", ["histogram", "robust"])
def test_badki_static_protocol_target(dorf_curves, imf):
    """Issue 3 target (static protocol): median inverse-CRF RMSE <= 0.01 at every noise level."""
    for noise in (0.0, 0.01):
        x, t, truth = loguniform_stacks(dorf_curves, noise)
        lut = calibrate_badki(x, t, imf=imf)
        err = inverse_crf_rmse(lut.double(), truth)
        assert float(err.median()) <= 0.01, (imf, noise, err)
        assert bool((lut.diff(dim=-1) >= 0).all())


def test_badki_robust_to_large_moving_object(dorf_curves):
    """A bright object over 30% of one frame: Badki with robust IMFs stays accurate, Debevec and histogram IMFs
    are biased (seed 001's claim)."""
    x, t, truth = dynamic_stacks(dorf_curves, 0.005)
    robust = inverse_crf_rmse(calibrate_badki(x, t).double(), truth)
    hist = inverse_crf_rmse(calibrate_badki(x, t, imf="histogram").double(), truth)
    debevec = inverse_crf_rmse(calibrate_debevec(x, t).double(), truth)
    assert float(robust.median()) <= 0.02, robust
    assert float(robust.median()) <= 0.5 * float(debevec.median()), (robust, debevec)
    assert float(robust.median()) < float(hist.median()), (robust, hist)


def test_badki_without_exposure_times():
    s = synthetic_stack(generator=2, frames=4, stops=1.0, height=64, width=64, channels=1, response="gamma",
                        dtype=torch.float64)
    lut = calibrate_badki(s.images, None, imf="histogram")
    # g(0.5) = 0.2 fixes the exponent: the shape is right up to g -> g^gamma; check the family fits the truth
    truth = s.inverse_response
    best = min(float(inverse_crf_rmse(lut.clamp_min(0) ** gm, truth)) for gm in torch.linspace(0.3, 3, 271).tolist())
    assert best < 0.02
    with_t = calibrate_badki(s.images, s.exposure, imf="histogram")
    assert float(inverse_crf_rmse(with_t, truth)) < 0.02


def test_badki_synthetic_scene_channels(device, dtype):
    s = synthetic_stack(generator=4, response="sigmoid", frames=4, stops=1.0, height=48, width=64, channels=3,
                        dtype=dtype, device=device)
    lut = calibrate_badki(s.images, s.exposure)
    assert lut.shape == (1, 3, 256) and lut.dtype == dtype and lut.device == s.images.device
    assert float(inverse_crf_rmse(lut, s.inverse_response)) < 0.02
    torch.testing.assert_close(lut[..., 128], torch.ones_like(lut[..., 128]))


def test_badki_batched_equals_single_and_order():
    s = synthetic_stack(batch=2, generator=6, frames=3, stops=1.0, height=48, width=48, channels=1,
                        dtype=torch.float64)
    both = calibrate_badki(s.images, s.exposure, imf="histogram", iterations=20)
    for b in range(2):
        one = calibrate_badki(s.images[b : b + 1], s.exposure[b : b + 1], imf="histogram", iterations=20)
        torch.testing.assert_close(both[b : b + 1], one, atol=1e-9, rtol=1e-7)
    perm = torch.tensor([1, 2, 0])
    torch.testing.assert_close(calibrate_badki(s.images[:, perm], s.exposure[:, perm], imf="histogram",
                                               iterations=20), both, atol=1e-9, rtol=1e-7)


def test_badki_deterministic_and_module():
    s = synthetic_stack(generator=7, frames=3, stops=1.0, height=48, width=48, channels=1)
    a = calibrate_badki(s.images, s.exposure, seed=3)
    b = calibrate_badki(s.images, s.exposure, seed=3)
    assert torch.equal(a, b)
    op = CalibrateBadki(seed=3)
    torch.testing.assert_close(op(s.images, s.exposure), a)
    kw = {k for k, p in inspect.signature(calibrate_badki).parameters.items() if p.kind == p.KEYWORD_ONLY}
    assert kw == set(op.get_config())
    assert get_op("calibration.badki").cls is CalibrateBadki
    assert isinstance(build_op("calibration.badki", {"imf": "histogram"}), CalibrateBadki)


def test_badki_bad_inputs():
    s = synthetic_stack(generator=1, frames=3, stops=1.0, height=32, width=32, channels=1)
    with pytest.raises(ShapeError):
        calibrate_badki(s.images[:, :1], s.exposure[:, :1])
    with pytest.raises(ExposureError):
        calibrate_badki(s.images, torch.tensor([[1.0, 1.0, 2.0]]))
    with pytest.raises(ValueRangeError):
        calibrate_badki(torch.ones_like(s.images), s.exposure, imf="histogram")
    for bad in ({"imf": "sift"}, {"group_size": 1}, {"degree": 1}, {"alpha": 1.5}, {"low": 0.5, "high": 0.4},
                {"seed": -1}):
        with pytest.raises(ConfigError):
            CalibrateBadki(**bad)
    x = s.images.clone()
    calibrate_badki(s.images, s.exposure, imf="histogram", iterations=5)
    assert torch.equal(x, s.images)


def _memorial_consistency(x, t, lut) -> float:
    """Median |log g(z_long) - log g(z_short) - log(t_long / t_short)| over pixels inside [0.2, 0.9] in two
    consecutive exposures: how well the curve linearises the real stack (no ground truth needed)."""
    from torchhdr.calibration.response import apply_response

    t_s, o = t.sort(dim=1)
    xs = x[:, o[0]]
    g = apply_response(lut.float(), xs)[0].double()
    z = xs[0]
    ok = (z[:-1] > 0.2) & (z[:-1] < 0.9) & (z[1:] > 0.2) & (z[1:] < 0.9)
    step = (t_s[0, 1:] / t_s[0, :-1]).log().double().view(-1, 1, 1, 1)
    r = g[1:].clamp_min(1e-9).log() - g[:-1].clamp_min(1e-9).log() - step
    return float(r[ok].abs().median())


def test_rank_methods_linearise_the_real_memorial_stack(data_dir):
    from torchhdr.io import read_stack

    s = read_stack(need(data_dir / "stacks" / "memorial"))
    # rows 0-31 and 736-767 of several frames hold solid blue bars that are not scene content
    x, t = s.images[None, :, :, 32:736], s.exposure[None].float()
    ref = _memorial_consistency(x, t, calibrate_debevec(x, t))
    badki = _memorial_consistency(x, t, calibrate_badki(x, t))
    lee = _memorial_consistency(x, t, calibrate_lee(x, t))
    # measured (median |log error| per stop): Debevec 0.062, Badki 0.068, Lee 0.14 (Robertson 0.050)
    assert badki <= 1.5 * ref, (badki, ref)
    assert lee <= 3.0 * ref, (lee, ref)
