import numpy as np
import pytest
import torch

from torchhdr.core.errors import ConfigError, DTypeError
from torchhdr.merge.weights import (
    MERGE_WEIGHTS,
    merge_weights,
    weight_floor,
    weights_hat,
    weights_opencv,
)


def test_hat_shape_and_ends(dtype, device):
    z = torch.linspace(0, 1, 11, dtype=dtype, device=device)
    w = weights_hat(z)
    assert w.dtype == dtype and w.device == z.device
    torch.testing.assert_close(w, torch.minimum(z, 1 - z))
    assert w[0] == 0 and w[-1] == 0 and float(w.max()) == pytest.approx(0.5)
    w2 = weights_hat(z, low=0.1, high=0.9)
    assert float(w2[0]) == 0.0 and float(w2[1]) == 0.0 and float(w2[5]) == pytest.approx(0.4)


def test_opencv_table_formula(device):
    k = torch.arange(256, dtype=torch.float64, device=device)
    w = weights_opencv(k / 255) * 255
    expected = torch.where(k < 128, k, 255 - k)
    expected[0] = expected[255] = 1e-6
    torch.testing.assert_close(w, expected, rtol=1e-12, atol=1e-15)
    assert bool((w > 0).all())  # no level has weight exactly 0 ...
    assert float(w[0]) < 1e-5 and float(w[255]) < 1e-5  # ... but the clipped ends are negligible


def test_opencv_weights_equal_installed_cv2():
    """Recover OpenCV's MergeDebevec weights by inverting it on two-frame stacks, compare with ours.

    Frame A is level 128 everywhere, frame B holds level k in column k; with a constant response (ln g = 0) and
    times (1, 1/e), OpenCV's log-domain average gives ln E = w(k) / (w(128) + w(k)), so w(k)/w(128) = x / (1 - x).
    """
    cv2 = pytest.importorskip("cv2")
    a = np.full((1, 256, 3), 128, np.uint8)
    b = np.tile(np.arange(256, dtype=np.uint8)[None, :, None], (1, 1, 3))
    resp = np.ones((256, 1, 3), np.float32)
    out = cv2.createMergeDebevec().process([a, b], np.array([1.0, np.exp(-1)], np.float32), resp)
    x = np.log(out[0, :, 0].astype(np.float64))
    ratio_cv = x / (1 - x)
    z = torch.arange(256, dtype=torch.float64) / 255
    ratio_ours = (weights_opencv(z) / weights_opencv(torch.tensor(128 / 255.0, dtype=torch.float64))).numpy()
    np.testing.assert_allclose(ratio_cv[1:255], ratio_ours[1:255], rtol=1e-4)
    np.testing.assert_allclose(ratio_cv[[0, 255]], ratio_ours[[0, 255]], atol=1e-6)


def test_opencv_weights_no_gradient_and_dtype():
    z = torch.rand(5, dtype=torch.float64, requires_grad=True)
    w = weights_opencv(z)
    assert w.dtype == torch.float64 and not w.requires_grad
    with pytest.raises(DTypeError, match="floating-point"):
        weights_opencv(torch.arange(3))


def test_dispatch_and_floor():
    z = torch.rand(7, dtype=torch.float64)
    torch.testing.assert_close(merge_weights(z, weights="hat"), weights_hat(z))
    torch.testing.assert_close(merge_weights(z, weights="opencv"), weights_opencv(z))
    assert weight_floor("hat") == 0.0
    assert weight_floor("opencv", torch.float64) == pytest.approx(1e-6 / 255)
    assert MERGE_WEIGHTS[:2] == ("hat", "opencv") and len(MERGE_WEIGHTS) == 12
    with pytest.raises(ConfigError, match="weights: expected one of 'hat', 'opencv', .*got 'tent'"):
        merge_weights(z, weights="tent")
