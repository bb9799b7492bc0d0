import pytest
import torch

from torchhdr.color import exp_radiance, log_radiance
from torchhdr.core.errors import ConfigError, DTypeError


def test_log_of_zero_is_finite(dtype, device):
    x = torch.tensor([0.0, 1.0, 10.0], dtype=dtype, device=device)
    y = log_radiance(x)
    assert bool(torch.isfinite(y).all()) and y.dtype == dtype
    assert float(y[0]) == pytest.approx(float(torch.log(torch.tensor(torch.finfo(dtype).tiny, dtype=dtype))))
    torch.testing.assert_close(y[1:], torch.log(x[1:]))
    torch.testing.assert_close(log_radiance(x, floor=1e-3)[0], torch.log(torch.tensor(1e-3, dtype=dtype)).to(device))


def test_gradient_and_inverse():
    x = torch.tensor([0.0, 0.5, 2.0], dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(log_radiance(x).sum(), x)
    assert bool(torch.isfinite(g).all()) and float(g[0]) == 0.0
    torch.testing.assert_close(g[1:], 1 / x.detach()[1:])
    torch.testing.assert_close(exp_radiance(log_radiance(x.detach()))[1:], x.detach()[1:])
    big = exp_radiance(torch.tensor([1e4, -1e4]))
    assert bool(torch.isfinite(big).all()) and float(big[0]) == torch.finfo(torch.float32).max and float(big[1]) == 0


def test_bad_args():
    with pytest.raises(ConfigError, match="floor: expected a finite number > 0"):
        log_radiance(torch.rand(2), floor=0.0)
    with pytest.raises(DTypeError, match="radiance: expected a floating-point"):
        log_radiance(torch.arange(2))
