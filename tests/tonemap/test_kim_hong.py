"""Kim & Hong 2006 (seed 000 eq. 17-18): the global curve, the TV exposure problem and its constraint."""

from __future__ import annotations

import pytest
import torch

from torchhdr.color import luminance
from torchhdr.tonemap import kim_hong2006_exposure, tonemap_kim_hong2006


def tv_energy(t, f, lam):
    gx = torch.nn.functional.pad(t[..., :, 1:] - t[..., :, :-1], (0, 1))
    gy = torch.nn.functional.pad(t[..., 1:, :] - t[..., :-1, :], (0, 0, 0, 1))
    return ((gx**2 + gy**2).sqrt().sum(dim=(1, 2, 3)) + lam * ((t - f) ** 2).sum(dim=(1, 2, 3)))


def test_global_curve_eq17(dtype, device, generator):
    x = (torch.rand(2, 3, 7, 9, generator=generator, dtype=torch.float64) + 1e-3).pow(4) * 100
    for e in (0.3, 0.1, 2.0):
        out = tonemap_kim_hong2006(x.to(dtype=dtype, device=device), local=False, e=e, gamma=None)
        lw = luminance(x)
        lum = lw / lw.amax(dim=(1, 2, 3), keepdim=True)  # normalised to [0, 1] by the maximum
        ref = (x * ((e + 1) / (e + lum) * lum / lw)).clamp(0, 1)
        tol = 1e-12 if dtype == torch.float64 else 2e-6
        torch.testing.assert_close(out.double().cpu(), ref, rtol=tol, atol=tol)
    grey = tonemap_kim_hong2006(x[:, :1], local=False, gamma=None)
    torch.testing.assert_close(grey.amax(dim=(1, 2, 3)), torch.ones(2, dtype=torch.float64))  # F(1) 1 = 1


def test_exposure_solves_the_constrained_tv_problem(generator):
    """Against a long reference run: the energy of eq. 18 decreases to its minimum; the iterates satisfy tau L <= 1;
    tau stays within [min F, max F] (the TV-L2 maximum principle)."""
    lum = torch.rand(2, 1, 24, 24, generator=generator, dtype=torch.float64).pow(3)
    lum[:, :, 8:16, 8:16] = 1.0  # a saturated block: the constraint t <= 1 / L is active there
    e, lam = 0.3, 0.05
    f = (e + 1) / (e + lum)
    energies = [tv_energy(kim_hong2006_exposure(lum, e=e, lambda_t=lam, iterations=n), f, lam) for n in (0, 50, 200)]
    ref_t = kim_hong2006_exposure(lum, e=e, lambda_t=lam, iterations=3000)
    ref = tv_energy(ref_t, f, lam)
    assert bool((energies[0] > energies[1]).all()) and bool((energies[1] >= energies[2] - 1e-9).all())
    assert bool(((energies[2] - ref) / ref < 2e-3).all())
    t200 = kim_hong2006_exposure(lum, e=e, lambda_t=lam, iterations=200)
    assert bool((t200 * lum <= 1 + 1e-12).all())
    assert bool((ref_t >= f.min() - 1e-9).all()) and bool((ref_t <= f.max() + 1e-9).all())
    assert float(ref_t.std()) < float(f.std())  # smoothed
    assert torch.equal(kim_hong2006_exposure(lum, iterations=0), f)


def test_local_result_and_ramp_monotone():
    """tau L on a ramp (one direction): the exact 1-D solution is F clipped to a band, non-decreasing along the ramp;
    the iteration gets there to within 1e-9 per step."""
    ramp = torch.logspace(-3, 2, 200, dtype=torch.float64).view(1, 1, 1, -1).expand(1, 3, 6, -1).contiguous()
    out = tonemap_kim_hong2006(ramp, gamma=None, iterations=300)
    d = out[0, :, :, 1:] - out[0, :, :, :-1]
    assert bool((d >= -1e-9).all())
    assert float(out.max()) <= 1.0


def test_local_equals_tau_times_normalised_luminance(generator):
    x = torch.rand(2, 3, 10, 12, generator=generator, dtype=torch.float64).pow(3) * 50
    out = tonemap_kim_hong2006(x, gamma=None, iterations=40, lambda_t=0.2)
    lw = luminance(x)
    lmax = lw.amax(dim=(1, 2, 3), keepdim=True)
    tau = kim_hong2006_exposure(lw / lmax, iterations=40, lambda_t=0.2)
    torch.testing.assert_close(out, (x * tau / lmax).clamp(0, 1))
    assert not torch.allclose(out, tonemap_kim_hong2006(x, gamma=None, local=False))


@pytest.mark.parametrize("local", [False, True])
def test_gradcheck(local, generator):
    x = (torch.rand(1, 3, 4, 4, generator=generator, dtype=torch.float64) * 5 + 0.1).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: tonemap_kim_hong2006(t, gamma=None, local=local, iterations=5), (x,))
