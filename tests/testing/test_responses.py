"""torchhdr.testing.responses: forward camera responses and their inverse LUTs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.conftest import need
from torchhdr.core.errors import ConfigError, ShapeError
from torchhdr.testing import (
    ChannelResponses,
    as_channel_responses,
    response_dorf,
    response_from_samples,
    response_gamma,
    response_polynomial,
    response_sigmoid,
)

X = torch.linspace(0, 1, 101, dtype=torch.float64)
RESPONSES = {
    "gamma": response_gamma(2.2),
    "sigmoid": response_sigmoid(),
    "sigmoid_concave": response_sigmoid(contrast=0.8, midpoint=0.3),
    "polynomial": response_polynomial([0.0, 1.8, -0.8]),
    "sampled": response_from_samples(X, X ** (1 / 1.8)),
}


@pytest.mark.parametrize("name", list(RESPONSES))
def test_forward_is_a_normalised_monotone_response(name, device, dtype):
    r = RESPONSES[name]
    x = torch.linspace(0, 1, 513, dtype=dtype, device=device)
    z = r.forward(x)
    assert z.shape == x.shape and z.dtype == dtype and z.device.type == device.type
    assert z[0].item() == pytest.approx(0.0, abs=1e-7) and z[-1].item() == pytest.approx(1.0, abs=1e-6)
    assert bool((z.diff() >= -1e-7).all())
    assert bool((z[1:-1] > x[1:-1]).all()) or name == "sigmoid"  # camera curves brighten (sigmoid has a toe)
    # inputs outside [0, 1] are clamped
    assert r.forward(torch.tensor([-1.0, 2.0], dtype=dtype, device=device)).tolist() == pytest.approx([0.0, 1.0])


@pytest.mark.parametrize("name", list(RESPONSES))
def test_inverse_inverts_forward_and_lut(name, dtype):
    r = RESPONSES[name]
    x = torch.linspace(0.01, 1, 200, dtype=dtype)
    tol = 2e-5 if dtype == torch.float32 else 1e-9
    torch.testing.assert_close(r.inverse(r.forward(x)), x, rtol=tol * 10, atol=tol)
    lut = r.inverse_lut(256, dtype=dtype)
    assert lut.shape == (256,) and lut.dtype == dtype
    assert lut[0].item() == pytest.approx(0.0, abs=1e-7) and lut[-1].item() == 1.0
    assert bool((lut.diff() >= 0).all())
    z = torch.linspace(0, 1, 256, dtype=torch.float64)
    torch.testing.assert_close(lut.double(), r.inverse(z), rtol=1e-6, atol=1e-7)


def test_closed_forms():
    z = torch.linspace(0, 1, 11, dtype=torch.float64)
    torch.testing.assert_close(response_gamma(2.2).inverse_lut(11, dtype=torch.float64), z**2.2)
    n, m = 1.5, 0.15
    x = torch.tensor([0.05, 0.15, 0.7], dtype=torch.float64)
    expected = (1 + m**n) * x**n / (x**n + m**n)
    torch.testing.assert_close(response_sigmoid(n, m).forward(x), expected)
    p = response_polynomial([1.0, 2.0, 3.0])  # p(x) = 1 + 2x + 3x^2, normalised (p - 1) / 5
    torch.testing.assert_close(p.forward(x), (2 * x + 3 * x**2) / 5)


def test_sampled_response_interpolates():
    xs = torch.tensor([0.0, 0.5, 1.0])
    r = response_from_samples(xs * 4.0, torch.tensor([10.0, 40.0, 50.0]))  # normalised to [0, 1] both ways
    assert r.forward(torch.tensor([0.25, 0.5, 0.75])).tolist() == pytest.approx([0.375, 0.75, 0.875])
    assert r.inverse(torch.tensor([0.375, 0.875])).tolist() == pytest.approx([0.25, 0.75])


def test_forward_is_differentiable():
    x = torch.linspace(0.05, 0.95, 7, dtype=torch.float64, requires_grad=True)
    for name in ("gamma", "sigmoid", "polynomial"):
        torch.autograd.gradcheck(RESPONSES[name].forward, (x,))
    # sampled: piecewise linear, gradient = local slope (check away from the knots)
    xk = torch.tensor([0.123, 0.456, 0.789], dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(RESPONSES["sampled"].forward, (xk,))


def test_channel_responses():
    r = ChannelResponses([response_gamma(1.0), response_gamma(2.0), response_sigmoid()])
    x = torch.rand(2, 4, 3, 5, 5, generator=torch.Generator().manual_seed(0))
    z = r.forward(x)
    torch.testing.assert_close(z[:, :, 0], x[:, :, 0])
    torch.testing.assert_close(z[:, :, 1], x[:, :, 1].sqrt())
    torch.testing.assert_close(r.inverse(z), x, rtol=1e-4, atol=1e-5)
    lut = r.inverse_lut(64)
    assert lut.shape == (3, 64)
    torch.testing.assert_close(lut[1], torch.linspace(0, 1, 64) ** 2)
    with pytest.raises(ShapeError, match="C = 3"):
        r.forward(torch.rand(1, 2, 4, 4))


def test_as_channel_responses():
    assert as_channel_responses("gamma", 3).channels == 3
    assert as_channel_responses(["gamma", "sigmoid"], 2).responses[1].name == "sigmoid"
    with pytest.raises(ConfigError, match="expected one of 'gamma'"):
        as_channel_responses("cubic", 3)
    with pytest.raises(ConfigError, match="expected 3 per-channel"):
        as_channel_responses(["gamma", "gamma"], 3)


def test_bad_parameters():
    with pytest.raises(ConfigError, match="gamma"):
        response_gamma(0.0)
    with pytest.raises(ConfigError, match="non-decreasing"):
        response_polynomial([0.0, 3.0, -2.0])  # p(1) = 1 but p peaks at x = 0.75
    with pytest.raises(ConfigError, match="coeffs"):
        response_polynomial([1.0])
    with pytest.raises(ShapeError, match="equal length"):
        response_from_samples(torch.linspace(0, 1, 5), torch.linspace(0, 1, 4))
    with pytest.raises(ConfigError, match="strictly increasing"):
        response_from_samples(torch.tensor([0.0, 0.5, 0.5, 1.0]), torch.linspace(0, 1, 4))
    with pytest.raises(ConfigError, match="non-decreasing"):
        response_from_samples(torch.linspace(0, 1, 4), torch.tensor([0.0, 0.6, 0.5, 1.0]))
    with pytest.raises(ConfigError, match="levels"):
        response_gamma().inverse_lut(1)


def test_dorf_curves_match_the_database(data_dir):
    path = need(data_dir / "crf" / "dorf" / "dorf_201_curves.npz")
    data = np.load(path)
    for k in (0, 57, 123, 200):
        r = response_dorf(str(path), k)
        irr, bright = torch.from_numpy(data["I"][k].astype(np.float64)), data["B"][k].astype(np.float64)
        # the forward curve reproduces the samples exactly
        np.testing.assert_allclose(r.forward(irr).numpy(), bright, atol=1e-7)
        # our inverse LUT agrees with the database's own inverse curve (invB grid -> invI) within one grid step
        assert np.allclose(data["invB"][k], np.linspace(0, 1, 1024), atol=1e-6)
        lut = r.inverse_lut(1024, dtype=torch.float64).numpy()
        assert np.abs(lut - data["invI"][k]).max() < 1.5 / 1023
    with pytest.raises(ConfigError, match="index"):
        response_dorf(str(path), 201)
