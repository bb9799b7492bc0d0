"""The weighting functions of torchhdr.merge.weights: each one's defining property."""

from __future__ import annotations

import math

import pytest
import torch

from torchhdr.core.errors import ConfigError, ShapeError
from torchhdr.merge.weights import (
    check_noise,
    merge_weights,
    noise_variance,
    response_at,
    weight_floor,
    weights_broad_hat,
    weights_gaussian,
    weights_granados,
    weights_hat,
    weights_kirk_andersen,
    weights_madden,
    weights_mann_picard,
    weights_mitsunaga_nayar,
    weights_robertson,
    weights_tocci,
    weights_tsin,
)


def _grid(dtype, device, n=101):
    return torch.linspace(0, 1, n, dtype=dtype, device=device)


def test_hat_gaussian_broad_hat_peak_at_mid_grey_and_vanish_at_clip(dtype, device):
    z = _grid(dtype, device)
    for fn in (weights_hat, weights_gaussian, weights_broad_hat, weights_robertson):
        w = fn(z)
        assert w.dtype == dtype and w.device == z.device
        assert float(w[0]) == 0.0 and float(w[-1]) == 0.0, fn.__name__
        assert float(w[50]) == float(w.max()) and float(w[50]) > float(w[49]) - 1e-6, fn.__name__  # peak at 0.5
        torch.testing.assert_close(w, w.flip(0), msg=fn.__name__)  # symmetric about 0.5
    # the broad hat is nearly flat: >= 0.99 on [0.2, 0.8] where the hat has fallen to 0.2 of its peak
    wb = weights_broad_hat(z)
    assert float(wb[20:81].min()) >= 0.99 and float(weights_hat(z)[20]) == pytest.approx(0.2)
    # the Gaussian has sigma 0.2: exp(-1/2) one sigma away
    assert float(weights_gaussian(z)[70]) == pytest.approx(math.exp(-0.5), rel=1e-5)


def test_robertson_curve_matches_opencv_table_and_scales_with_t_squared():
    """OpenCV's RobertsonWeights: q = 255 / 4, w(i) = e4 / (e4 - 1) exp(-(i / q - 2)^2) + 1 / (1 - e4)."""
    i = torch.arange(256, dtype=torch.float64)
    e4 = math.exp(4.0)
    ref = e4 / (e4 - 1) * torch.exp(-((i / (255 / 4) - 2) ** 2)) + 1 / (1 - e4)
    ours = weights_robertson(i / 255)
    torch.testing.assert_close(ours[1:255], ref[1:255], rtol=1e-12, atol=1e-14)
    assert float(ours[0]) == 0.0 and float(ours[255]) == 0.0 and abs(float(ref[0])) < 1e-15
    t = torch.tensor([0.5, 2.0, 8.0], dtype=torch.float64)
    z = torch.full((3,), 0.3, dtype=torch.float64)
    torch.testing.assert_close(weights_robertson(z, t), weights_robertson(z) * t * t)


def test_mann_picard_is_response_derivative_and_mitsunaga_nayar_snr(dtype):
    """On g(z) = z^2 (a LUT): f'(X) = 1 / g'(z) = 1 / (2 z); g / g' = z / 2; for a linear camera g / g' ~ t."""
    lut = torch.linspace(0, 1, 1025, dtype=dtype).pow(2).view(1, 1025)
    z = torch.tensor([0.1, 0.25, 0.5, 0.8], dtype=dtype).view(1, 1, 1, 1, 4)
    lin, slope = response_at(lut, z)
    torch.testing.assert_close(lin, z * z, rtol=0, atol=2.5e-7)  # linear interpolation: error <= h^2 / 4
    torch.testing.assert_close(slope, 2 * z, rtol=2e-3, atol=0)  # slope of the LUT segment
    torch.testing.assert_close(weights_mann_picard(z, slope), 1 / (2 * z), rtol=2e-3, atol=0)
    torch.testing.assert_close(weights_mitsunaga_nayar(z, lin, slope), z / 2, rtol=2e-3, atol=0)
    # linear camera, one radiance seen at three times: w_MN proportional to t (Granados et al.)
    t = torch.tensor([1.0, 2.0, 4.0], dtype=dtype)
    zl = 0.2 * t
    w = weights_mitsunaga_nayar(zl, zl, torch.ones_like(zl))
    torch.testing.assert_close(w / w[0], t)
    for fn, args in ((weights_mann_picard, (slope,)), (weights_mitsunaga_nayar, (lin, slope))):
        zc = torch.tensor([0.0, 1.0], dtype=dtype)
        assert fn(zc, *[torch.ones(2, dtype=dtype)] * len(args)).eq(0).all()


def test_kirk_andersen_is_t_squared_over_variance(dtype):
    gen = torch.Generator().manual_seed(3)
    z = (0.05 + 0.9 * torch.rand(20, generator=gen, dtype=torch.float64)).to(dtype)
    lin = z.pow(2.2)
    slope = 2.2 * z.pow(1.2)
    t = (0.01 + torch.rand(20, generator=gen, dtype=torch.float64)).to(dtype)
    noise = {"gain": 0.01, "read": 0.003, "dark": 0.02}
    w = weights_kirk_andersen(z, lin, slope, t, noise=noise, levels=256)
    var = noise_variance(lin, t, noise) + (slope / 255) ** 2 / 12
    ratio = w * var / (t * t)
    torch.testing.assert_close(ratio, torch.ones_like(ratio), rtol=1e-5, atol=0)
    # without noise parameters: quantisation only, t^2 / g'^2 up to a constant
    w0 = weights_kirk_andersen(z, lin, slope, t, levels=256)
    r0 = w0 * slope * slope / (t * t)
    torch.testing.assert_close(r0, torch.full_like(r0, 12 * 255.0**2), rtol=1e-5, atol=0)


def test_tsin_is_inverse_std_of_the_pixel_value(dtype):
    z = torch.tensor([0.0, 0.2, 0.5, 0.9, 1.0], dtype=dtype)
    lin, slope, t = z.pow(2.2), 2.2 * z.pow(1.2), torch.tensor(0.5, dtype=dtype)
    noise = {"gain": 0.02, "read": 0.01}
    w = weights_tsin(z, lin, slope, t, noise=noise)
    var_z = noise_variance(lin, t, noise) / slope.clamp_min(1e-30) ** 2 + 1 / (12 * 255**2)
    torch.testing.assert_close(w[1:4], var_z[1:4].rsqrt(), rtol=1e-5, atol=0)
    assert float(w[0]) == 0 and float(w[-1]) == 0


def test_granados_formula_pixel_gain_and_dark_frame():
    """Seed 004 eq. 1: w = t^2 K^2 a^2 / (K^2 t (a mu_x + 2 mu_D) + 2 sigma_R^2), in electrons; here in signal units
    (K = gain, s = K a t mu_x, D = K mu_D)."""
    k_e, mu_x, mu_d, sig_r = 0.05, 40.0, 3.0, 0.01  # DN / e-, e- / s, e- / s, DN
    t = torch.tensor([0.25, 1.0, 4.0], dtype=torch.float64)
    a = torch.tensor(0.8, dtype=torch.float64)
    eq1 = t**2 * k_e**2 * a**2 / (k_e**2 * t * (a * mu_x + 2 * mu_d) + 2 * sig_r**2)
    signal = k_e * a * t * mu_x
    z = torch.full((3,), 0.5, dtype=torch.float64)
    noise = {"gain": k_e, "read": sig_r, "dark": k_e * mu_d, "dark_frame": True}
    w = weights_granados(z, signal, t, noise=noise, pixel_gain=a)
    # eq. 1 weighs X in e- / s, we weigh E = s / (a t) = K X in signal units: w = eq1 / K^2 (a common scale)
    torch.testing.assert_close(w * k_e**2, eq1, rtol=1e-12, atol=0)
    assert bool((w[1:] > w[:-1]).all())  # longer exposures of the same radiance are less noisy relative to t
    assert float(weights_granados(torch.ones(1), torch.ones(1), torch.ones(1), noise=noise)) == 0.0  # clipped


def test_madden_picks_longest_unsaturated_exposure():
    t = torch.tensor([[4.0, 1.0, 16.0, 2.0]])
    z = torch.tensor([[0.9, 0.3, 1.0, 0.6], [0.0, 0.01, 0.0, 0.02], [1.0, 1.0, 1.0, 1.0]]).t()  # (N, 3 pixels)
    w = weights_madden(z.reshape(1, 4, 1, 1, 3), t)[0, :, 0, 0]
    # pixel 0: 16 s frame saturated -> the 4 s frame; pixel 1: 2 s frame (longest with 0 < z < 1); pixel 2: none
    assert w[:, 0].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert w[:, 1].tolist() == [0.0, 0.0, 0.0, 1.0]
    assert w[:, 2].tolist() == [0.0, 0.0, 0.0, 0.0]
    # equal exposures tie and share; a mask (usable) removes a frame from the contest
    t2 = torch.tensor([[1.0, 2.0, 2.0]])
    z2 = torch.tensor([0.2, 0.4, 0.5]).view(1, 3, 1, 1, 1)
    assert weights_madden(z2, t2).flatten().tolist() == [0.0, 1.0, 1.0]
    usable = torch.tensor([True, False, False]).view(1, 3, 1, 1, 1)
    assert weights_madden(z2, t2, usable=usable).flatten().tolist() == [1.0, 0.0, 0.0]


def test_tocci_blends_near_saturation_and_reduces_to_madden_below():
    t = torch.tensor([[1.0, 4.0, 16.0]])
    zs = []
    for z16 in (0.5, 0.8, 0.9, 0.95, 0.999, 1.0):  # value of the longest frame
        zs.append(torch.tensor([0.05, 0.3, z16]))
    z = torch.stack(zs, dim=1).view(1, 3, 1, 1, len(zs))
    w = weights_tocci(z, t, low=0.8)[0, :, 0, 0]  # (N, pixels)
    madden = weights_madden(z, t)[0, :, 0, 0]
    torch.testing.assert_close(w[:, :2], madden[:, :2])  # up to `low` the longest frame takes everything
    trust = ((1 - z[0, 2, 0, 0]) / 0.2).clamp(0, 1)
    torch.testing.assert_close(w[2], trust)  # the longest frame's share falls linearly to 0 at saturation
    torch.testing.assert_close(w[1], 1 - trust)  # ... and the next shorter frame takes the rest
    torch.testing.assert_close(w.sum(0), torch.ones(len(zs)))
    assert bool((w[2, 1:] <= w[2, :-1]).all())  # monotone along the ramp (no banding jumps)
    with pytest.raises(ConfigError, match="low"):
        weights_tocci(z, t, low=1.0)
    with pytest.raises(ShapeError, match=r"\(B, N, C, H, W\) and \(B, N\)"):
        weights_tocci(z[0], t)


def test_merge_weights_dispatch_and_requirements():
    gen = torch.Generator().manual_seed(0)
    z = torch.rand(1, 3, 3, 2, 2, generator=gen, dtype=torch.float64)
    t = torch.tensor([[0.5, 1.0, 2.0]], dtype=torch.float64)
    g = torch.linspace(0, 1, 256, dtype=torch.float64).pow(2.2).expand(3, 256)
    torch.testing.assert_close(merge_weights(z, weights="gaussian"), weights_gaussian(z))
    torch.testing.assert_close(merge_weights(z, weights="robertson", exposure=t),
                               weights_robertson(z, t[:, :, None, None, None]))
    lin, slope = response_at(g, z)
    torch.testing.assert_close(merge_weights(z, weights="mann_picard", exposure=t, response=g),
                               weights_mann_picard(z, slope))
    torch.testing.assert_close(merge_weights(z, weights="madden", exposure=t), weights_madden(z, t))
    noise = {"gain": 1e-3, "read": 1e-3}
    torch.testing.assert_close(merge_weights(z, weights="granados", exposure=t, response=g, noise=noise),
                               weights_granados(z, lin, t[:, :, None, None, None], noise=check_noise(noise)))
    with pytest.raises(ConfigError, match="needs exposure times"):
        merge_weights(z, weights="kirk_andersen")
    with pytest.raises(ConfigError, match="needs the inverse response"):
        merge_weights(z, weights="mitsunaga_nayar", exposure=t)
    with pytest.raises(ConfigError, match="needs noise parameters"):
        merge_weights(z, weights="granados", exposure=t, response=g)
    assert weight_floor("madden") == 0.0


@pytest.mark.parametrize(
    ("noise", "err", "msg"),
    [
        ([1, 2], ConfigError, "expected a mapping"),
        ({"gain": 1.0}, ConfigError, "missing read"),
        ({"gain": 1.0, "read": 0.1, "shot": 2}, ConfigError, "unknown key.*shot"),
        ({"gain": -1.0, "read": 0.1}, ConfigError, "noise.gain: expected a finite number >= 0"),
        ({"gain": 0, "read": 0}, ConfigError, "gain > 0 or read > 0"),
        ({"gain": 1, "read": 0, "dark_frame": "yes"}, ConfigError, "dark_frame: expected a bool"),
        ({"gain": 1, "read": 0, "pixel_gain": torch.ones(3, 3)}, ShapeError, r"pixel_gain: expected a \(B, C, H, W\)"),
        ({"gain": 1, "read": 0, "pixel_gain": torch.zeros(1, 1, 2, 2)}, ConfigError, "finite values > 0"),
    ],
)
def test_check_noise_rejects_bad_parameters(noise, err, msg):
    with pytest.raises(err, match=msg):
        check_noise(noise)
