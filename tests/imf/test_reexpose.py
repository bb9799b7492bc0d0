"""imf.reexpose: frames mapped to the reference exposure (or back) with a known response or with IMFs alone."""

from __future__ import annotations

import pytest
import torch

from torchhdr.core.errors import (
    ConfigError,
    DeviceError,
    ExposureError,
    ShapeError,
    ValueRangeError,
)
from torchhdr.imf import imf_histogram
from torchhdr.imf.reexpose import Reexpose, reexpose, reexposure_valid
from torchhdr.pipeline import build_op
from torchhdr.testing import synthetic_stack, well_exposed

Q = 1.0 / 255.0
GAMMA = 2.2
STOPS = 2.0
# 8-bit quantisation bound for the default gamma-2.2 stack, 2 stops apart. Mapping the short frame to the reference
# multiplies its rounding error (<= Q/2) by the slope of the IMF, (t_ref / t_n)^(1/gamma) = 4^(1/2.2) = 1.878, and
# the reference frame has its own rounding error (<= Q/2): |Z'_n - Z_ref| <= Q/2 (1 + 1.878) = 1.44 Q.
SLOPE = 2.0 ** (STOPS / GAMMA)
BOUND_RESPONSE = 0.5 * Q * (1.0 + SLOPE)
# With histogram IMFs, tau(k) is the median reference value of the pixels at level k: both it and a pixel's own
# reference value lie in the image of k's quantisation cell (width SLOPE Q) widened by the reference rounding (Q/2
# each side): |tau(Z_n) - Z_ref| <= (SLOPE + 1) Q = 2.88 Q.
BOUND_IMF = (SLOPE + 1.0) * Q


@pytest.fixture(scope="module")
def stack8():
    return synthetic_stack(frames=3, height=48, width=64, bits=8, stops=STOPS, response="gamma", generator=3)


def _both_well_exposed(images, ref):
    we = well_exposed(images)
    return (we & we[:, ref : ref + 1]).expand_as(images)


def test_to_reference_with_true_response_reproduces_reference(stack8, device, dtype):
    s = stack8
    z = s.images.to(device, dtype)
    out = reexpose(z, s.exposure.to(device, dtype), s.inverse_response.to(device, dtype))
    assert out.shape == z.shape and out.dtype == dtype and out.device.type == device.type
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    sel = _both_well_exposed(z, s.reference)
    for n in (0, 2):
        assert int(sel[:, n].sum()) > 3000
        err = (out[:, n] - z[:, s.reference]).abs()[sel[:, n]]
        # measured: max 1.43 Q (n = 0, 4x brighter), 0.76 Q (n = 2, 4x darker); mean 0.51 Q / 0.27 Q
        assert float(err.max()) <= BOUND_RESPONSE + 1e-5, float(err.max()) / Q
        assert float(err.max()) <= 1.5 * Q
        assert float(err.mean()) <= 0.6 * Q


def test_to_reference_with_histogram_imf_close_to_true_response(stack8, device, dtype):
    s = stack8
    z = s.images.to(device, dtype)
    out_imf = reexpose(z, s.exposure.to(device, dtype), imf=imf_histogram(z))
    out_rsp = reexpose(z, s.exposure.to(device, dtype), s.inverse_response.to(device, dtype))
    sel = _both_well_exposed(z, s.reference)
    for n in (0, 2):
        err = (out_imf[:, n] - z[:, s.reference]).abs()[sel[:, n]]
        # measured: max 1.63 Q / 0.82 Q, mean 0.50 Q / 0.27 Q (about the true response's)
        assert float(err.max()) <= BOUND_IMF, float(err.max()) / Q
        assert float(err.mean()) <= 0.6 * Q
        diff = (out_imf[:, n] - out_rsp[:, n]).abs()[sel[:, n]]
        assert float(diff.mean()) <= 0.5 * Q


def test_exposure_is_not_needed_with_imf(stack8):
    z = stack8.images
    tau = imf_histogram(z)
    assert torch.equal(reexpose(z, None, imf=tau), reexpose(z, stack8.exposure, imf=tau))


def test_from_reference_with_true_response_predicts_each_frame(stack8, device, dtype):
    s = stack8
    z = s.images.to(device, dtype)
    out = reexpose(z, s.exposure.to(device, dtype), s.inverse_response.to(device, dtype), direction="from_reference")
    sel = _both_well_exposed(z, s.reference)
    for n in (0, 2):
        err = (out[:, n] - z[:, n]).abs()[sel[:, n]]
        # ref -> long frame amplifies the reference's rounding: same bound as to_reference (measured 1.43 Q / 0.77 Q)
        assert float(err.max()) <= BOUND_RESPONSE + 1e-5, float(err.max()) / Q


@pytest.mark.parametrize("mode", ["response", "imf"])
def test_from_reference_is_inverse_of_to_reference(stack8, mode, device, dtype):
    s = stack8
    z = s.images.to(device, dtype)
    t = s.exposure.to(device, dtype)
    kw = {"response": s.inverse_response.to(device, dtype)} if mode == "response" else {"imf": imf_histogram(z)}
    back = reexpose(z, t, direction="from_reference", **kw)  # slot n: reference seen at frame n's exposure
    again = reexpose(back, t, **kw)  # and mapped to the reference exposure again
    zr = z[:, s.reference : s.reference + 1].expand_as(z)
    unclipped = (back > 0) & (back < 1)
    if mode == "imf":  # tau_n^{-1}(y) is defined for y in [tau_n(0), tau_n(1)] (beyond it clips)
        tau = kw["imf"]
        unclipped &= (zr >= tau[..., :1, None]) & (zr <= tau[..., -1:, None])
    for n in (0, 2):
        assert int(unclipped[:, n].sum()) > 3000
        err = (again[:, n] - zr[:, n]).abs()[unclipped[:, n]]
        assert float(err.max()) <= (1e-5 if dtype == torch.float32 else 1e-10)


def test_from_reference_inverts_an_analytic_imf(device, dtype, generator):
    levels = 256
    grid = torch.linspace(0, 1, levels, dtype=dtype, device=device)
    imf = torch.stack([grid.sqrt(), grid, grid.pow(3.0)]).reshape(1, 3, 1, levels).expand(1, 3, 2, levels)
    z = torch.rand(1, 3, 2, 8, 8, generator=generator, dtype=torch.float64).to(device, dtype)
    out = reexpose(z, None, imf=imf, reference=1, direction="from_reference")
    zr = z[:, 1]
    # tau_0 = sqrt -> tau_0^{-1}(y) = y^2; tau_2 = z^3 -> y^(1/3); piecewise-linear LUT interpolation error only
    assert torch.allclose(out[:, 0], zr.pow(2), atol=2e-3)
    assert torch.allclose(out[:, 2], zr.pow(1 / 3), atol=2e-2)
    assert (out[:, 2] - zr.pow(1 / 3)).abs().mean() <= 1e-3
    assert torch.equal(out[:, 1], zr)


@pytest.mark.parametrize("direction", ["to_reference", "from_reference"])
@pytest.mark.parametrize("reference", [0, 2, -1, None])
def test_reference_slot_unchanged(stack8, direction, reference):
    s = stack8
    ref = 1 if reference is None else reference % 3
    for kw in ({"response": s.inverse_response}, {"imf": imf_histogram(s.images, reference=reference)}):
        out = reexpose(s.images, s.exposure, reference=reference, direction=direction, **kw)
        assert torch.equal(out[:, ref], s.images[:, ref])
        others = [n for n in range(3) if n != ref]
        assert not torch.equal(out[:, others], s.images[:, others])


def test_known_values_with_a_linear_response():
    g = torch.linspace(0, 1, 11).expand(1, 1, 11)
    z = torch.tensor([0.1, 0.2, 0.4]).reshape(1, 3, 1, 1, 1)
    t = torch.tensor([[1.0, 2.0, 4.0]])
    out = reexpose(z, t, g, reference=1)  # Z * t_ref / t_n: 0.2, 0.2, 0.2
    assert torch.allclose(out.flatten(), torch.tensor([0.2, 0.2, 0.2]), atol=1e-6)
    out = reexpose(z, t, g, reference=1, direction="from_reference")  # Z_ref * t_n / t_ref: 0.1, 0.2, 0.4
    assert torch.allclose(out.flatten(), torch.tensor([0.1, 0.2, 0.4]), atol=1e-6)
    out = reexpose(z, t, g, reference=0, direction="from_reference")  # 0.1, 0.2, 0.4
    assert torch.allclose(out.flatten(), torch.tensor([0.1, 0.2, 0.4]), atol=1e-6)
    out = reexpose(torch.full((1, 3, 1, 1, 1), 0.5), t, g, reference=2)  # 0.5 * 4 and 0.5 * 2 clip to 1
    assert out.flatten().tolist() == [1.0, 1.0, 0.5]


def test_batched_equals_per_item():
    s = synthetic_stack(batch=2, frames=3, height=16, width=20, bits=8, generator=5)
    tau = imf_histogram(s.images)
    for direction in ("to_reference", "from_reference"):
        for kw in ({"response": s.inverse_response}, {"imf": tau}):
            full = reexpose(s.images, s.exposure, direction=direction, **kw)
            for i in range(2):
                one = {k: v[i : i + 1] for k, v in kw.items()}
                item = reexpose(s.images[i : i + 1], s.exposure[i : i + 1], direction=direction, **one)
                assert torch.allclose(full[i : i + 1], item, atol=1e-6)
    # a (C, L) response shared by the batch
    shared = reexpose(s.images, s.exposure, s.inverse_response[0])
    assert torch.allclose(shared, reexpose(s.images, s.exposure, s.inverse_response[:1].expand(2, -1, -1)))


def test_module_equals_function_and_builds_from_registry(stack8):
    s = stack8
    op = Reexpose(reference=0, direction="from_reference")
    assert op.get_config() == {"reference": 0, "direction": "from_reference"}
    assert "direction='from_reference'" in op.extra_repr()
    ref = reexpose(s.images, s.exposure, s.inverse_response, reference=0, direction="from_reference")
    assert torch.equal(op(s.images, s.exposure, response=s.inverse_response), ref)
    tau = imf_histogram(s.images)
    built = build_op("imf.reexpose")
    assert torch.equal(built(s.images, s.exposure, imf=tau), reexpose(s.images, s.exposure, imf=tau))
    assert built.op_name == "imf.reexpose"


def test_inputs_not_modified(stack8):
    s = stack8
    z, t, g = s.images.clone(), s.exposure.clone(), s.inverse_response.clone()
    tau = imf_histogram(z)
    tau0 = tau.clone()
    for direction in ("to_reference", "from_reference"):
        reexpose(z, t, g, direction=direction)
        reexpose(z, t, imf=tau, direction=direction)
    assert torch.equal(z, s.images) and torch.equal(t, s.exposure) and torch.equal(g, s.inverse_response)
    assert torch.equal(tau, tau0)


@pytest.mark.parametrize("direction", ["to_reference", "from_reference"])
def test_gradcheck(direction, generator):
    z = (0.1 + 0.8 * torch.rand(1, 3, 2, 2, 3, generator=generator, dtype=torch.float64)).requires_grad_()
    t = torch.tensor([[0.5, 1.0, 2.0]], dtype=torch.float64)
    g = torch.linspace(0, 1, 32, dtype=torch.float64).pow(2.2).expand(1, 2, 32)
    tau = torch.linspace(0, 1, 32, dtype=torch.float64).pow(0.7).expand(1, 3, 2, 32).contiguous()
    assert torch.autograd.gradcheck(lambda x: reexpose(x, t, g, direction=direction), (z,), eps=1e-7, atol=1e-5)
    assert torch.autograd.gradcheck(lambda x: reexpose(x, t, imf=tau, direction=direction), (z,), eps=1e-7, atol=1e-5)
    out = reexpose(z, t, g, direction=direction)
    (grad,) = torch.autograd.grad(out.sum(), z)
    assert bool((grad != 0).any())


def test_reexposure_valid():
    z = torch.tensor([[0.0, 0.5], [0.5, 0.5], [1.0, 0.5]]).reshape(1, 3, 2, 1, 1).expand(1, 3, 2, 2, 2)
    z = z.clone()
    z[0, 1, 1, 0, 0] = 1.0  # one channel of the reference clipped at one pixel
    m = reexposure_valid(z)
    assert m.shape == (1, 3, 1, 2, 2) and m.dtype == torch.bool
    assert m[0, :, 0].flatten(1).tolist() == [[False] * 4, [False, True, True, True], [False] * 4]
    mf = reexposure_valid(z, direction="from_reference")
    assert torch.equal(mf, m[:, 1:2].expand_as(mf))
    mm = reexposure_valid(torch.full((1, 2, 1, 1, 1), 0.02), low=0.05)
    assert not bool(mm.any())
    with pytest.raises(ConfigError, match="direction: expected one of"):
        reexposure_valid(z, direction="sideways")
    with pytest.raises(ConfigError, match="low, high: expected low < high"):
        reexposure_valid(z, low=0.6, high=0.4)
    with pytest.raises(ConfigError, match="high: expected a number in"):
        reexposure_valid(z, high=1.5)
    with pytest.raises(ConfigError, match="reference: expected an int <= 2"):
        reexposure_valid(z, reference=3)


def test_valid_mask_marks_where_to_reference_is_trustworthy(stack8):
    s = stack8
    out = reexpose(s.images, s.exposure, s.inverse_response)
    valid = reexposure_valid(s.images).expand_as(out)
    ref = s.images[:, s.reference : s.reference + 1].expand_as(out)
    # long frame (n = 2) saturated: mapped to the reference it under-predicts what the reference recorded
    bad = ~valid[:, 2] & (s.images[:, 2] >= 1)
    assert int(bad.sum()) > 0
    assert float((ref[:, 2] - out[:, 2])[bad].max()) > 10 * Q


def test_bad_inputs(stack8):
    s = stack8
    z, t, g = s.images, s.exposure, s.inverse_response
    tau = imf_histogram(z)
    with pytest.raises(ConfigError, match="exactly one of response .* or imf .*got both"):
        reexpose(z, t, g, tau)
    with pytest.raises(ConfigError, match="exactly one of response .* or imf .*got neither"):
        reexpose(z, t)
    with pytest.raises(ConfigError, match="direction: expected one of 'to_reference', 'from_reference'"):
        reexpose(z, t, g, direction="backwards")
    with pytest.raises(ConfigError, match="reference: expected an int <= 2"):
        reexpose(z, t, g, reference=3)
    with pytest.raises(ConfigError, match="reference: expected an int >= -3"):
        reexpose(z, t, g, reference=-4)
    with pytest.raises(ConfigError, match="reference: expected an int"):
        reexpose(z, t, g, reference=1.0)
    with pytest.raises(ShapeError, match=r"response: expected a 3-D tensor \(B, C, L\) or \(C, L\)"):
        reexpose(z, t, g[:, :, None])
    with pytest.raises(ShapeError, match=r"response: expected \(B, C, L\) with B in \(1, 1\), C in \(1, 3\)"):
        reexpose(z, t, g[:, :2])
    with pytest.raises(ShapeError, match=r"imf: expected \(B, N, C, L\) = \(1, 3, 3 or 1, L >= 2\)"):
        reexpose(z, t, imf=tau[:, :2])
    with pytest.raises(ShapeError, match=r"imf: expected \(B, N, C, L\)"):
        reexpose(z, t, imf=tau[0])
    with pytest.raises(ValueRangeError, match="imf"):
        reexpose(z, t, imf=tau * 2)
    with pytest.raises(ExposureError, match="exposure times are required"):
        reexpose(z, None, g)
    with pytest.raises(ExposureError, match=r"expected shape \(B, N\) = \(1, 3\)"):
        reexpose(z, t[:, :2], g)
    with pytest.raises(ExposureError, match="> 0"):
        reexpose(z, -t, g)
    with pytest.raises(ShapeError, match=r"images: expected .*\(B, N, C, H, W\)"):
        reexpose(z[0], t, g)
    with pytest.raises(ValueRangeError, match="images"):
        reexpose(z * 2, t, g)
    with pytest.raises(ConfigError, match="direction"):
        Reexpose(direction="up")
    with pytest.raises(ConfigError, match="reference: expected an int"):
        Reexpose(reference="middle")
    if torch.cuda.is_available():
        with pytest.raises(DeviceError, match="response is on"):
            reexpose(z, t, g.cuda())
