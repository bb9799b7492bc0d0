"""tonemap_log: log(1 + x) / log(1 + x_white) of the key-normalised luminance."""

from __future__ import annotations

import torch

from torchhdr.color import luminance
from torchhdr.tonemap import TonemapLog, tonemap_log


def test_formula_and_white_point(dtype, device, generator):
    x = (torch.rand(2, 3, 6, 7, generator=generator, dtype=torch.float64) + 1e-3).pow(4) * 100
    for kw in ({}, {"exposure": 4.0}, {"white": 3.0}):
        out = tonemap_log(x.to(dtype=dtype, device=device), gamma=None, **kw)
        lw = luminance(x)
        lavg = torch.exp(torch.log(lw + 1e-6 * lw.amax(dim=(1, 2, 3), keepdim=True)).mean(dim=(1, 2, 3),
                                                                                           keepdim=True))
        xx = kw.get("exposure", 1.0) * lw / lavg
        xw = kw.get("white") or xx.amax(dim=(1, 2, 3), keepdim=True)
        ref = (x * torch.log1p(xx) / torch.log1p(torch.as_tensor(xw, dtype=torch.float64)) / lw).clamp(0, 1)
        tol = 1e-12 if dtype == torch.float64 else 2e-6
        torch.testing.assert_close(out.double().cpu(), ref, rtol=tol, atol=tol)
    grey = tonemap_log(x[:, :1], gamma=None)
    torch.testing.assert_close(grey.amax(dim=(1, 2, 3)), torch.ones(2, dtype=torch.float64))


def test_strictly_increasing_below_white_and_gradcheck(generator):
    ramp = torch.logspace(-5, 4, 1000, dtype=torch.float64).view(1, 1, 1, -1)
    out = tonemap_log(ramp, gamma=None, white=1e3)[0, 0, 0]
    below = out < 1
    assert bool((out.diff()[below[1:]] > 0).all()) and bool((out.diff() >= 0).all())
    x = (torch.rand(1, 3, 3, 3, generator=generator, dtype=torch.float64) * 5 + 0.1).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: tonemap_log(t, gamma=None), (x,))
    assert TonemapLog(white=2.0).get_config() == {"exposure": 1.0, "white": 2.0, "gamma": "srgb", "delta": 1e-6}
