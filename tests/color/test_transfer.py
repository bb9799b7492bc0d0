import kornia
import pytest
import torch

from torchhdr.color import gamma_decode, gamma_encode, linear_to_srgb, srgb_to_linear
from torchhdr.core.errors import ConfigError, DTypeError


def test_srgb_matches_kornia_and_round_trips(dtype, device):
    x = torch.linspace(0, 1, 3 * 1001, dtype=dtype, device=device).view(1, 3, 1001, 1)
    tol = {"rtol": 0, "atol": 1e-12} if dtype == torch.float64 else {"rtol": 0, "atol": 1e-6}
    torch.testing.assert_close(linear_to_srgb(x), kornia.color.linear_rgb_to_rgb(x), **tol)
    torch.testing.assert_close(srgb_to_linear(x), kornia.color.rgb_to_linear_rgb(x), **tol)
    torch.testing.assert_close(srgb_to_linear(linear_to_srgb(x)), x, **tol)
    assert linear_to_srgb(x).dtype == dtype


def test_srgb_any_shape_and_values():
    grey = torch.tensor([0.0, 0.0031308, 0.18, 1.0]).view(1, 1, 2, 2)
    out = linear_to_srgb(grey)
    assert out.shape == grey.shape
    torch.testing.assert_close(out.view(-1)[[0, 3]], torch.tensor([0.0, 1.0]))
    assert float(out.view(-1)[2]) == pytest.approx(0.4614, abs=1e-4)  # middle grey
    # the two segments meet at the knee
    k = torch.tensor([0.0031308 - 1e-7, 0.0031308 + 1e-7], dtype=torch.float64)
    a, b = linear_to_srgb(k)
    assert abs(float(a - b)) < 1e-5
    stack = torch.rand(2, 3, 1, 4, 4)
    torch.testing.assert_close(srgb_to_linear(stack)[:, 1], srgb_to_linear(stack[:, 1]))


def test_gradients_finite_at_zero():
    x = torch.tensor([0.0, 1e-3, 0.5, 1.0], dtype=torch.float64, requires_grad=True)
    for fn in (linear_to_srgb, srgb_to_linear, lambda t: gamma_encode(t, gamma=2.2), lambda t: gamma_decode(t)):
        (g,) = torch.autograd.grad(fn(x).sum(), x)
        assert bool(torch.isfinite(g).all())
    y = torch.tensor([0.02, 0.3, 0.7], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(linear_to_srgb, (y,))
    assert torch.autograd.gradcheck(srgb_to_linear, (y,))
    assert torch.autograd.gradcheck(lambda t: gamma_encode(t, gamma=2.4), (y,))


def test_gamma_round_trip_and_clipping(dtype):
    x = torch.linspace(0, 2, 101, dtype=dtype)
    torch.testing.assert_close(gamma_decode(gamma_encode(x, gamma=2.2), gamma=2.2), x, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(gamma_encode(x, gamma=2.0), x.sqrt(), rtol=1e-5, atol=0)
    neg = gamma_encode(torch.tensor([-1.0, 0.0], dtype=dtype))
    assert torch.equal(neg, torch.zeros(2, dtype=dtype))
    assert torch.equal(gamma_decode(torch.tensor([-1.0, 0.0])), torch.zeros(2))


def test_inputs_not_modified():
    x = torch.rand(1, 3, 4, 4)
    before = x.clone()
    for fn in (linear_to_srgb, srgb_to_linear, gamma_encode, gamma_decode):
        fn(x)
        assert torch.equal(x, before)


@pytest.mark.parametrize("fn", [gamma_encode, gamma_decode])
@pytest.mark.parametrize("gamma", [0, -2.2, float("nan"), "2.2"])
def test_bad_gamma(fn, gamma):
    with pytest.raises(ConfigError, match="gamma: expected"):
        fn(torch.rand(3), gamma=gamma)


@pytest.mark.parametrize("fn", [linear_to_srgb, srgb_to_linear, gamma_encode, gamma_decode])
def test_integer_input_rejected(fn):
    with pytest.raises(DTypeError, match="x: expected a floating-point tensor"):
        fn(torch.arange(3))


def test_srgb_encode_is_the_textbook_curve_over_any_range():
    """The encoding selects its segment with a min() (the power segment lies under the line above the knee):
    equal to the textbook piecewise formula in float64, negative and > 1 values included, except in the 2.2e-9
    wide window just below the knee where the standard's two segments do not quite meet (there it returns the
    power segment's knee value, at most 2.9e-8 below the line)."""
    knee = 0.0031308
    x = torch.cat([torch.linspace(-0.5, 2.0, 200001, dtype=torch.float64),
                   torch.linspace(knee - 1e-6, knee + 1e-6, 20001, dtype=torch.float64)])
    ref = torch.where(x <= knee, 12.92 * x, 1.055 * x.clamp_min(knee) ** (1 / 2.4) - 0.055)
    err = (linear_to_srgb(x) - ref).abs()
    window = (x > knee - 2.3e-9) & (x <= knee)
    assert float(err[~window].max()) <= 1e-12
    assert bool(window.any()) and float(err[window].max()) <= 2.9e-8
    assert torch.isnan(linear_to_srgb(torch.tensor([float("nan")]))).all()  # NaN is not hidden
