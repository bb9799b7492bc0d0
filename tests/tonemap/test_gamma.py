import pytest
import torch

from torchhdr.color import gamma_encode, linear_to_srgb
from torchhdr.core.errors import ConfigError, ValueRangeError
from torchhdr.tonemap import TonemapGamma, tonemap_gamma


def test_scale_clip_encode(dtype, device):
    x = torch.tensor([0.0, 0.1, 0.4, 0.8, 3.0], dtype=dtype, device=device).view(1, 1, 1, 5)
    torch.testing.assert_close(tonemap_gamma(x, exposure=2.0, gamma=None), (2 * x).clamp(0, 1))
    torch.testing.assert_close(tonemap_gamma(x, exposure=2.0), linear_to_srgb((2 * x).clamp(0, 1)))
    torch.testing.assert_close(tonemap_gamma(x, gamma=2.2), gamma_encode(x.clamp(0, 1), gamma=2.2))
    out = tonemap_gamma(x * 100)
    assert out.dtype == dtype and float(out.min()) >= 0 and float(out.max()) <= 1


def test_auto_exposure_per_image():
    x = torch.rand(3, 3, 5, 5, dtype=torch.float64) * torch.tensor([1.0, 50.0, 0.0]).view(3, 1, 1, 1).double()
    out = tonemap_gamma(x, exposure="auto", gamma=None)
    torch.testing.assert_close(out[:2].amax(dim=(1, 2, 3)), torch.ones(2, dtype=torch.float64))
    assert torch.equal(out[2], torch.zeros_like(out[2]))  # black stays black
    torch.testing.assert_close(tonemap_gamma(x * 7, exposure="auto"), tonemap_gamma(x, exposure="auto"))
    for i in range(3):
        torch.testing.assert_close(out[i : i + 1], tonemap_gamma(x[i : i + 1], exposure="auto", gamma=None))


def test_module_and_gradient():
    x = (torch.rand(1, 3, 3, 3, dtype=torch.float64) * 0.8 + 0.05).requires_grad_(True)
    op = TonemapGamma(exposure=1.1, gamma="srgb")
    assert op.op_name == "tonemap.gamma" and op.get_config() == {"exposure": 1.1, "gamma": "srgb"}
    torch.testing.assert_close(op(x), tonemap_gamma(x, exposure=1.1))
    assert torch.autograd.gradcheck(lambda t: tonemap_gamma(t, exposure=1.1), (x,))


@pytest.mark.parametrize(
    "kw, msg",
    [({"exposure": 0}, "exposure: expected a finite number > 0"), ({"exposure": "bright"}, "exposure: expected 'auto'"),
     ({"gamma": 0.0}, "gamma: expected 'srgb', a finite number > 0 or None")],
)
def test_bad_args(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        tonemap_gamma(torch.rand(1, 3, 2, 2), **kw)
    with pytest.raises(ConfigError, match=msg):
        TonemapGamma(**kw)


def test_bad_radiance():
    with pytest.raises(ValueRangeError, match="radiance: expected finite values"):
        tonemap_gamma(torch.full((1, 1, 2, 2), float("nan")))
