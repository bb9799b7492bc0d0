import torch

from torchhdr.core import numerics


def test_safe_log_and_div_are_finite(dtype):
    x = torch.tensor([0.0, 1.0, 2.0], dtype=dtype)
    assert torch.isfinite(numerics.safe_log(x)).all()
    d = numerics.safe_div(torch.ones(3, dtype=dtype), x, fill=7.0)
    assert d.tolist() == [7.0, 1.0, 0.5]


def test_safe_div_gradient_is_finite():
    den = torch.tensor([0.0, 2.0], dtype=torch.float64, requires_grad=True)
    numerics.safe_div(torch.ones(2, dtype=torch.float64), den).sum().backward()
    assert torch.isfinite(den.grad).all()


def test_lstsq_scale_recovers_factor(generator):
    ref = torch.rand(2, 3, 8, 8, generator=generator, dtype=torch.float64)
    s = numerics.lstsq_scale(ref / 4.0, ref, dims=(1, 2, 3))
    assert torch.allclose(s.flatten(), torch.full((2,), 4.0, dtype=torch.float64))


def test_eps_tiny_and_accum():
    assert numerics.eps(torch.float64) == torch.finfo(torch.float64).eps
    assert numerics.tiny(torch.float32) == torch.finfo(torch.float32).tiny
    assert numerics.accum_dtype(torch.float16) == torch.float32
    assert numerics.accum_dtype(torch.float64) == torch.float64
