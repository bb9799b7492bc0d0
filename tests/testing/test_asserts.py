"""torchhdr.testing.asserts: pass on close inputs, fail with the measured numbers otherwise."""

from __future__ import annotations

import pytest
import torch

from torchhdr import metrics
from torchhdr.testing import assert_radiance_close, assert_response_close, synthetic_stack


def test_assert_radiance_close_passes_up_to_scale_and_reports():
    s = synthetic_stack(batch=2, height=16, width=24, generator=0)
    m = assert_radiance_close(s.radiance * 123.0, s.radiance, min_psnr_mu=80.0, min_psnr_l=80.0, max_log_rmse=1e-4)
    assert set(m) == {"psnr_mu", "psnr_l", "log_rmse"} and m["psnr_mu"].shape == (2,)


def test_assert_radiance_close_fails_with_numbers():
    s = synthetic_stack(batch=2, height=16, width=24, generator=0)
    noisy = s.radiance * (1 + 0.3 * torch.rand(s.radiance.shape, generator=torch.Generator().manual_seed(1)))
    expected = metrics.psnr_mu(noisy, s.radiance)
    with pytest.raises(AssertionError, match=r"PSNR-mu \[[0-9.]+, [0-9.]+\] dB < 60.0 dB") as info:
        assert_radiance_close(noisy, s.radiance, min_psnr_mu=60.0)
    assert f"{expected[0].item():.4g}" in str(info.value)
    with pytest.raises(AssertionError, match="log2-radiance RMSE"):
        assert_radiance_close(noisy, s.radiance, min_psnr_mu=None, max_log_rmse=1e-3)
    with pytest.raises(AssertionError, match="PSNR-L"):
        assert_radiance_close(noisy, s.radiance, min_psnr_mu=None, min_psnr_l=90.0)


def test_assert_response_close():
    z = torch.linspace(0, 1, 256)
    truth = z.pow(2.2).expand(2, 3, 256)
    rmse = assert_response_close(5.0 * truth, truth, max_rmse=1e-6)
    assert rmse.shape == (2,)
    with pytest.raises(AssertionError, match=r"inverse-CRF RMSE \[[0-9.e-]+, [0-9.e-]+\] > 0.01"):
        assert_response_close(z.pow(1.5).expand(2, 3, 256), truth, max_rmse=0.01)
