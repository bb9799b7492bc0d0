"""imf.histogram: intensity mapping functions by histogram specification (Grossberg & Nayar 2003)."""

from __future__ import annotations

import pytest
import torch

from torchhdr.core.errors import (
    ConfigError,
    DeviceError,
    DTypeError,
    ShapeError,
    ValueRangeError,
)
from torchhdr.imf import (
    IMFHistogram,
    apply_imf,
    imf_histogram,
    level_histograms,
    match_histograms,
)
from torchhdr.imf import histogram as imf_mod
from torchhdr.testing import synthetic_stack

LO, HI = 0.05, 0.95  # "unsaturated": both the level and its true image lie in [LO, HI]


def true_imf(s, levels: int) -> torch.Tensor:
    """Ground-truth tau_n(z) = f(min(k_n g(z), 1)), k_n = t_ref / t_n, per channel: (B, N, C, L) float64."""
    b, n = s.exposure.shape
    c = s.images.shape[2]
    z = torch.linspace(0, 1, levels, dtype=torch.float64).reshape(1, 1, 1, levels).expand(1, c, 1, levels)
    x = s.forward_response.inverse(z)  # sensor exposure X with f(X) = z, (1, C, 1, L)
    t = s.exposure.double().cpu()
    k = t[:, s.reference : s.reference + 1] / t
    xr = (x[None] * k[:, :, None, None, None]).clamp(0, 1)
    return s.forward_response.forward(xr.reshape(b * n, c, 1, levels)).reshape(b, n, c, levels)


def unsaturated(tt: torch.Tensor) -> torch.Tensor:
    z = torch.linspace(0, 1, tt.shape[-1], dtype=torch.float64)
    return (z >= LO) & (z <= HI) & (tt >= LO) & (tt <= HI)


@pytest.fixture(scope="module")
def stack8():
    return synthetic_stack(frames=3, height=96, width=128, bits=8, generator=3)


def test_matches_true_imf_8bit(stack8, device, dtype):
    s = stack8
    images = s.images.to(device, dtype)
    tau = imf_histogram(images)
    assert tau.shape == (1, 3, 3, 256) and tau.dtype == dtype and tau.device.type == device.type
    tt = true_imf(s, 256)
    occupied = level_histograms(s.images).cpu() > 0
    sel = unsaturated(tt) & occupied
    for n in (0, 2):
        assert int(sel[0, n].sum()) > 200  # the comparison covers most of the range
        err = (tau[0, n].double().cpu() - tt[0, n]).abs()[sel[0, n]]
        # measured: 1.21/255 (short frame to reference, 4x), 0.17/255 (long frame)
        assert float(err.max()) <= 2 / 255, f"frame {n}: max error {float(err.max()) * 255:.3f}/255"


@pytest.mark.parametrize("response", ["sigmoid", "per_channel_gamma"])
def test_matches_true_imf_other_responses(response):
    resp = "sigmoid" if response == "sigmoid" else [2.0, 2.4, 1.8]  # per-channel gammas
    if response != "sigmoid":
        from torchhdr.testing import response_gamma

        resp = [response_gamma(g) for g in resp]
    s = synthetic_stack(frames=3, height=64, width=96, bits=8, response=resp, generator=5)
    tau = imf_histogram(s.images).double()
    tt = true_imf(s, 256)
    sel = unsaturated(tt) & (level_histograms(s.images) > 0)
    err = (tau - tt).abs()[sel]
    assert float(err.max()) <= 2 / 255, f"max error {float(err.max()) * 255:.3f}/255"


def test_16bit_levels(device):
    s = synthetic_stack(frames=3, height=64, width=96, bits=16, levels=65536, generator=3, device=device)
    tau = imf_histogram(s.images, levels=65536)
    assert tau.shape == (1, 3, 3, 65536)
    tt = true_imf(s, 65536)
    sel = unsaturated(tt) & (level_histograms(s.images, levels=65536).cpu() > 0)
    err = (tau.double().cpu() - tt).abs()[sel]
    assert int(sel.sum()) > 10000
    # measured 0.006/255: 16-bit levels resolve the mapping far below one 8-bit step
    assert float(err.max()) <= 0.05 / 255, f"max error {float(err.max()) * 255:.4f}/255"
    assert bool((tau.diff(dim=-1) >= 0).all())


def test_monotone_and_reference_identity(stack8, device, dtype):
    images = stack8.images.to(device, dtype)
    for ref in (0, 1, 2, -1):
        tau = imf_histogram(images, reference=ref)
        assert bool((tau.diff(dim=-1) >= 0).all())
        assert tau.min() >= 0 and tau.max() <= 1
        grid = torch.linspace(0, 1, 256, dtype=dtype, device=device).expand(3, 256)
        assert torch.equal(tau[0, ref % 3], grid)


def test_default_reference_is_middle_frame():
    s = synthetic_stack(frames=5, height=32, width=48, stops=1.0, generator=2)
    assert torch.equal(imf_histogram(s.images), imf_histogram(s.images, reference=2))


def _compose(outer: torch.Tensor, inner: torch.Tensor) -> torch.Tensor:
    """outer(inner(z)) for LUTs (C, L) by linear interpolation."""
    from torchhdr.calibration.response import apply_response

    return apply_response(outer.unsqueeze(0), inner.unsqueeze(0).unsqueeze(-2))[0, :, 0]


def test_forward_inverse_round_trip(stack8):
    s = stack8
    images = s.images.double()
    a, b = 1, 2
    tau_ab = imf_histogram(images, reference=b)[0, a]  # frame a -> frame b
    tau_ba = imf_histogram(images, reference=a)[0, b]  # frame b -> frame a
    round_trip = _compose(tau_ab, tau_ba)  # b -> a -> b
    tt = true_imf(s, 256)[0, b]  # b -> a (reference a = 1 = s.reference)
    z = torch.linspace(0, 1, 256, dtype=torch.float64)
    sel = unsaturated(tt) & (level_histograms(s.images)[0, b] > 0)
    err = (round_trip - z).abs()[sel]
    assert int(sel.sum()) > 300
    assert float(err.max()) <= 2 / 255, f"round trip max error {float(err.max()) * 255:.3f}/255"


def test_batched_equals_per_item():
    s = synthetic_stack(batch=3, frames=3, height=32, width=48, generator=7)
    m = torch.rand(3, 3, 1, 32, 48, generator=torch.Generator().manual_seed(0)) > 0.2
    for mask in (None, m):
        full = imf_histogram(s.images, mask)
        for i in range(3):
            one = imf_histogram(s.images[i : i + 1], None if mask is None else mask[i : i + 1])
            assert torch.equal(full[i : i + 1], one)
    assert imf_histogram(s.images[:0]).shape == (0, 3, 3, 256)


def test_mask_excludes_pasted_object(stack8):
    s = stack8
    images = s.images.clone()
    # paste a bright flat object into frame 0 only (it moved in, say): breaks the equal-histogram assumption
    images[:, 0, :, 20:70, 30:100] = 0.8
    mask = torch.ones(1, 3, 1, 96, 128, dtype=torch.bool)
    mask[:, 0, :, 20:70, 30:100] = False
    tt = true_imf(s, 256)
    sel = unsaturated(tt) & (level_histograms(images, mask) > 0)  # levels still seen outside the mask
    err_plain = (imf_histogram(images).double() - tt).abs()[:, 0][sel[:, 0]].max()
    err_masked = (imf_histogram(images, mask).double() - tt).abs()[:, 0][sel[:, 0]].max()
    assert float(err_plain) > 10 / 255  # the object corrupts the unmasked estimate
    assert float(err_masked) <= 2 / 255, f"masked max error {float(err_masked) * 255:.3f}/255"


def test_blocked_equals_vectorised_histograms(monkeypatch):
    g = torch.Generator().manual_seed(1)
    x = torch.rand(2, 3, 2, 5, 7, generator=g)
    x[0, 0, 0, 0, :3] = torch.tensor([0.0, 1.0, 0.25])
    valid = torch.rand(2, 3, 1, 5, 7, generator=g) > 0.3
    monkeypatch.setattr(imf_mod, "_CPU_BLOCK", 4)  # several blocks per row
    for lv in (2, 256, 65536):
        for m in (None, valid):
            mv = None if m is None else m.expand(2, 3, 2, 5, 7).flatten(-2)
            blocked = imf_mod._hist_blocked(x.flatten(-2), lv, mv)
            vect = imf_mod._hist_vectorised(x.flatten(-2), lv, mv)
            assert torch.equal(blocked, vect)
            expect = torch.round(x * (lv - 1)).long() if m is None else None
            if expect is not None:  # nearest level (no exact .5 ties in random data)
                ref = torch.nn.functional.one_hot(expect.flatten(-2), lv).sum(-2)
                assert torch.equal(blocked, ref)


def test_level_histograms_counts_and_mask():
    x = torch.tensor([0.0, 0.2, 0.5, 1.0]).reshape(1, 1, 1, 2, 2)
    assert level_histograms(x, levels=3).tolist() == [[[[2, 1, 1]]]]  # 0.2 * 2 rounds to level 0
    m = torch.tensor([True, False, True, True]).reshape(1, 1, 1, 2, 2)
    assert level_histograms(x, m, levels=3).tolist() == [[[[1, 1, 1]]]]


def test_match_histograms_empty_rows_identity_and_no_nan():
    h = torch.tensor([[0.0, 0.0, 0.0, 0.0], [3.0, 0.0, 1.0, 0.0]])
    tau = match_histograms(h, h.flip(0))
    assert torch.isfinite(tau).all()
    grid = torch.linspace(0, 1, 4, dtype=torch.float64)
    assert torch.equal(tau[0], grid) and torch.equal(tau[1], grid)  # one side empty in each row
    # empty low/high source levels map to the ends of the reference's support
    src = torch.tensor([0.0, 2.0, 2.0, 0.0])
    ref = torch.tensor([0.0, 0.0, 2.0, 2.0])
    assert (match_histograms(src, ref) * 3).tolist() == [1.5, 2.0, 3.0, 3.0]


def test_apply_imf_maps_frames_to_reference(stack8, device, dtype):
    s = stack8
    images = s.images.to(device, dtype)
    tau = imf_histogram(images)
    mapped = apply_imf(tau, images)
    assert mapped.shape == images.shape and mapped.dtype == dtype
    ref = images[:, 1:2].expand_as(images)
    ok = (images >= LO) & (images <= HI) & (ref >= LO) & (ref <= HI)
    mapped_err = (mapped - ref).abs()[ok].mean()
    raw_err = (images - ref).abs()[ok].mean()
    assert float(mapped_err) < 1.5 / 255 and float(raw_err) > 20 / 255
    assert torch.allclose(mapped[:, 1], images[:, 1], atol=1e-6)  # identity LUT for the reference
    # 8-bit values hit LUT entries exactly
    idx = torch.round(images * 255).long()
    assert torch.allclose(mapped, torch.gather(tau.unsqueeze(-2).unsqueeze(-2).expand(*images.shape, 256)
                                               .reshape(*images.shape, 256), -1, idx.unsqueeze(-1))[..., 0],
                          atol=1e-6)


def test_apply_imf_gradcheck():
    g = torch.Generator().manual_seed(0)
    lut = torch.rand(1, 2, 1, 5, generator=g, dtype=torch.float64).cumsum(-1).requires_grad_()
    x = (torch.rand(1, 2, 1, 2, 3, generator=g, dtype=torch.float64) * 0.9 + 0.05).requires_grad_()
    assert torch.autograd.gradcheck(apply_imf, (lut, x))


def test_module_equals_function_and_input_untouched(stack8):
    images = stack8.images.clone()
    before = images.clone()
    mask = torch.ones(1, 3, 1, 96, 128, dtype=torch.bool)
    mask[..., :10, :] = False
    mask_before = mask.clone()
    op = IMFHistogram(reference=0, levels=64)
    assert op.get_config() == {"reference": 0, "levels": 64}
    assert torch.equal(op(images), imf_histogram(images, reference=0, levels=64))
    assert torch.equal(op(images, mask), imf_histogram(images, mask, reference=0, levels=64))
    tau = op(images)
    apply_imf(tau, images)
    assert torch.equal(images, before) and torch.equal(mask, mask_before)
    assert "reference=0" in repr(op) and op.op_name == "imf.histogram"


def test_bad_inputs():
    x = torch.rand(1, 3, 3, 8, 8)
    with pytest.raises(ShapeError, match=r"expected a 5-D tensor"):
        imf_histogram(x[0])
    with pytest.raises(DTypeError, match=r"floating-point"):
        imf_histogram((x * 255).to(torch.int16))  # (uint8 codes are taken)
    with pytest.raises(ValueRangeError, match=r"<= 1"):
        imf_histogram(x * 2)
    bad = x.clone()
    bad[0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueRangeError, match=r"finite"):
        imf_histogram(bad)
    with pytest.raises(ConfigError, match=r"reference: expected an int <= 2, got 3"):
        imf_histogram(x, reference=3)
    with pytest.raises(ConfigError, match=r"levels: expected an int >= 2"):
        imf_histogram(x, levels=1)
    with pytest.raises(DTypeError, match=r"mask: expected a bool tensor"):
        imf_histogram(x, torch.ones(1, 3, 1, 8, 8))
    with pytest.raises(ShapeError, match=r"mask: expected a shape broadcastable"):
        imf_histogram(x, torch.ones(1, 2, 1, 8, 8, dtype=torch.bool))
    with pytest.raises(ShapeError, match=r"lut: expected \(B, N, C, L\)"):
        apply_imf(torch.rand(1, 2, 3, 256), x)
    with pytest.raises(ShapeError, match=r"source, reference: expected two histograms of one shape"):
        match_histograms(torch.ones(4), torch.ones(5))
    with pytest.raises(ValueRangeError, match=r"source: expected values >= 0"):
        match_histograms(-torch.ones(4), torch.ones(4))
    with pytest.raises(ConfigError, match=r"reference: expected an int frame index or None, got 'mid'"):
        IMFHistogram(reference="mid")
    with pytest.raises(ConfigError, match=r"reference: expected an int frame index or None, got True"):
        IMFHistogram(reference=True)
    with pytest.raises(ConfigError, match=r"levels: expected an int >= 2"):
        IMFHistogram(levels=0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a second device")
def test_mask_on_other_device():
    x = torch.rand(1, 3, 3, 8, 8, device="cuda")
    with pytest.raises(DeviceError, match=r"mask is on"):
        imf_histogram(x, torch.ones(1, 3, 1, 8, 8, dtype=torch.bool))


@pytest.fixture(scope="module")
def frobisher(data_dir):
    """frobisher_001 (3 JPEG, 1/8, 1, 8 s) as a (1, 3, 3, H, W) float stack, read with PIL."""
    import numpy as np
    from PIL import Image

    from ..conftest import need

    folder = need(data_dir / "stacks" / "frobisher_001")
    files = sorted(folder.glob("*.jpg"))
    u8 = np.stack([np.asarray(Image.open(f).convert("RGB")) for f in files])
    return torch.from_numpy(u8).permute(0, 3, 1, 2).float().div(255)[None]


def test_real_stack_maps_frames_onto_reference(frobisher):
    x = frobisher
    tau = imf_histogram(x)  # reference: middle frame (1 s)
    mapped = apply_imf(tau, x)
    for n in (0, 2):
        ref = x[:, 1]
        ok = (x[:, n] >= LO) & (x[:, n] <= HI) & (ref >= LO) & (ref <= HI)
        err = (mapped[:, n] - ref).abs()[ok].mean()
        raw = (x[:, n] - ref).abs()[ok].mean()
        # measured: 2.89/255 (1/8 s frame) and 1.32/255 (8 s frame), against 86/255 and 100/255 unmapped
        assert float(err) <= 4 / 255 and float(raw) > 50 / 255, (n, float(err) * 255, float(raw) * 255)


def test_real_stack_agrees_with_colour_hdri_response(frobisher, data_dir):
    """The IMF implied by colour-hdri's Debevec CRF on the same stack, tau = g^-1(k g(z)), k = t_ref / t_n."""
    import numpy as np

    from torchhdr.calibration.response import invert_response

    from ..conftest import need

    path = need(data_dir / "reference" / "colour_hdri" / "calibration"
                / "test_camera_response_function_Debevec1997_crfs.npy")
    g = torch.from_numpy(np.load(path)).double().T.contiguous().clamp_min(0)  # (3, 256)
    tau = imf_histogram(frobisher).double()
    z = torch.linspace(0, 1, 256, dtype=torch.float64)
    for n, k in ((0, 8.0), (2, 1 / 8)):
        tt = invert_response(g.unsqueeze(0), (g * k).reshape(1, 3, 1, 256)).reshape(3, 256)
        ok = (z >= LO) & (z <= HI) & (tt >= LO) & (tt <= HI)
        err = (tau[0, n] - tt).abs()[ok]
        # measured mean 1.12/255 (frame 0) and 0.33/255 (frame 2); the CRF is itself an estimate from JPEGs
        assert float(err.mean()) <= 2 / 255, (n, float(err.mean()) * 255)


def test_half_precision_bins_like_float32():
    s = synthetic_stack(frames=3, height=16, width=24, bits=8, generator=1)
    # float16 holds 8-bit values to within 0.12 of a level: same bins at L = 256 (not at 16-bit levels)
    assert torch.equal(level_histograms(s.images.half()), level_histograms(s.images))
    for lv in (256, 65536):  # x * 65535 would overflow float16: scaled in float32
        assert int(level_histograms(s.images.half(), levels=lv)[..., -1].sum()) == int((s.images == 1).sum())
        tau = imf_histogram(s.images.half(), levels=lv)
        assert tau.dtype == torch.float16 and torch.isfinite(tau).all()


def test_pipeline_step_with_mask():
    from torchhdr.pipeline import Pipeline

    cfg = {"version": 1, "inputs": ["images", "mask"], "outputs": ["imf"],
           "steps": [{"op": "imf.histogram", "args": {"reference": 0, "levels": 128}}]}
    pipe = Pipeline.from_config(cfg)
    assert Pipeline.from_config(pipe.to_config()).to_config() == pipe.to_config()
    s = synthetic_stack(frames=3, height=16, width=24, generator=4)
    mask = torch.rand(1, 3, 1, 16, 24, generator=torch.Generator().manual_seed(2)) > 0.3
    out = pipe({"images": s.images, "mask": mask})
    assert torch.equal(out["imf"], imf_histogram(s.images, mask, reference=0, levels=128))
