import kornia
import pytest
import torch

from torchhdr.color import LUMINANCE_WEIGHTS, luminance
from torchhdr.core.errors import ConfigError, DTypeError, ShapeError


def test_weights_and_shapes(dtype, device, generator):
    x = torch.rand(2, 3, 4, 5, generator=generator).to(dtype=dtype, device=device)
    y = luminance(x)
    assert y.shape == (2, 1, 4, 5) and y.dtype == dtype and y.device == x.device
    wr, wg, wb = LUMINANCE_WEIGHTS["rec709"]
    torch.testing.assert_close(y, wr * x[:, 0:1] + wg * x[:, 1:2] + wb * x[:, 2:3])
    for name in ("rec709", "bt601"):
        assert sum(LUMINANCE_WEIGHTS[name]) == pytest.approx(1.0)
    torch.testing.assert_close(luminance(torch.ones_like(x)), torch.ones_like(y))  # white stays 1
    stack = torch.rand(2, 4, 3, 4, 5, generator=generator).to(dtype=dtype, device=device)
    ys = luminance(stack)
    assert ys.shape == (2, 4, 1, 4, 5)
    torch.testing.assert_close(ys[:, 1], luminance(stack[:, 1]))


def test_bt601_matches_kornia(generator):
    x = torch.rand(2, 3, 6, 6, generator=generator, dtype=torch.float64)
    torch.testing.assert_close(luminance(x, weights="bt601"), kornia.color.rgb_to_grayscale(x))


def test_grey_passes_through_as_copy_and_input_untouched():
    x = torch.rand(1, 1, 3, 3)
    y = luminance(x)
    assert torch.equal(y, x) and y.data_ptr() != x.data_ptr()
    rgb = torch.rand(1, 3, 3, 3)
    before = rgb.clone()
    luminance(rgb)
    assert torch.equal(rgb, before)


def test_linear_and_differentiable():
    x = torch.rand(1, 3, 2, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(luminance, (x,))
    torch.testing.assert_close(luminance(3 * x.detach()), 3 * luminance(x.detach()))


@pytest.mark.parametrize(
    "x, kw, err, msg",
    [
        (torch.rand(3, 4, 4), {}, ShapeError,
         r"expected a \(B, C, H, W\) or \(B, N, C, H, W\) tensor, got shape \(3, 4, 4\)"),
        (torch.rand(1, 2, 4, 4), {}, ShapeError, r"expected 1 or 3 channels \(dim -3\), got 2"),
        (torch.ones(1, 3, 2, 2, dtype=torch.uint8), {}, DTypeError, "floating-point"),
        (torch.rand(1, 3, 2, 2), {"weights": "rec2020"}, ConfigError, "weights: expected one of 'rec709', 'bt601'"),
    ],
)
def test_bad_input(x, kw, err, msg):
    with pytest.raises(err, match=msg):
        luminance(x, **kw)
