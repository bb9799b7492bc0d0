"""End-to-end accuracy on synthetic stacks with known ground truth, against OpenCV in the same run.

Stacks: 10 DoRF camera curves (indices ``round(linspace(0, 200, 10))``) plus gamma 2.2 and the default sigmoid,
each rendered by :func:`torchhdr.testing.synthetic_stack` with its defaults (64 x 96, 3 frames 2 stops apart,
8-bit), one seed per stack, both noiseless and with mild Poisson-Gaussian noise ``(shot, read) = (0.01, 0.001)``.

(a) calibrate_debevec: median inverse-CRF RMSE <= 0.02 (OpenCV's createCalibrateDebevec median is printed).
(b) calibrate_debevec + merge_debevec on the noisy static stacks: PSNR-mu >= 35 dB for every stack, and the median
    >= OpenCV createCalibrateDebevec + createMergeDebevec on the same stacks.

Run with ``-s`` to see the measured numbers.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.conftest import need
from torchhdr import metrics
from torchhdr.testing import response_dorf, synthetic_stack

cv2 = pytest.importorskip("cv2")
calibration = pytest.importorskip("torchhdr.calibration")
merge = pytest.importorskip("torchhdr.merge")
if not hasattr(calibration, "calibrate_debevec") or not hasattr(merge, "merge_debevec"):
    pytest.skip("calibrate_debevec / merge_debevec not available", allow_module_level=True)

DORF_INDICES = [int(round(v)) for v in np.linspace(0, 200, 10)]  # 0, 22, 44, 67, 89, 111, 133, 156, 178, 200
NOISE = (0.01, 0.001)
MIN_PSNR_MU = 35.0
MAX_MEDIAN_CRF_RMSE = 0.02


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    old_t, old_cv = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    yield
    torch.set_num_threads(old_t)
    cv2.setNumThreads(old_cv)


def _stacks(data_dir, noise):
    path = need(data_dir / "crf" / "dorf" / "dorf_201_curves.npz")
    responses = [(f"dorf[{k}]", response_dorf(str(path), k)) for k in DORF_INDICES]
    responses += [("gamma2.2", "gamma"), ("sigmoid", "sigmoid")]
    stacks = [synthetic_stack(response=r, noise=noise, generator=100 + i) for i, (_, r) in enumerate(responses)]
    cat = {k: torch.cat([getattr(s, k) for s in stacks]) for k in ("images", "exposure", "inverse_response", "radiance")}
    cat["names"] = [n for n, _ in responses]
    return cat


def _opencv(images: torch.Tensor, exposure: torch.Tensor):
    """OpenCV Debevec calibration + merge per stack: uint8 BGR frames, float32 times. Returns RGB LUTs, radiance."""
    luts, rads = [], []
    for b in range(images.shape[0]):
        frames = [
            np.ascontiguousarray((images[b, n].permute(1, 2, 0).numpy()[..., ::-1] * 255).round().astype(np.uint8))
            for n in range(images.shape[1])
        ]
        times = exposure[b].numpy().astype(np.float32)
        resp = cv2.createCalibrateDebevec().process(frames, times)  # (256, 1, 3) BGR
        hdr = cv2.createMergeDebevec().process(frames, times, resp)  # (H, W, 3) BGR float32
        luts.append(torch.from_numpy(resp[:, 0, ::-1].T.copy()))
        rads.append(torch.from_numpy(hdr[..., ::-1].copy()).permute(2, 0, 1))
    return torch.stack(luts), torch.stack(rads)


@pytest.fixture(scope="module")
def clean(data_dir):
    return _stacks(data_dir, None)


@pytest.fixture(scope="module")
def noisy(data_dir):
    s = _stacks(data_dir, NOISE)
    s["cv_lut"], s["cv_rad"] = _opencv(s["images"], s["exposure"])
    return s


def _fmt(x) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in torch.as_tensor(x).tolist()) + "]"


@pytest.mark.parametrize("which", ["clean", "noisy"])
def test_calibrate_debevec_recovers_known_responses(which, request):
    s = request.getfixturevalue(which)
    lut = calibration.calibrate_debevec(s["images"], s["exposure"])
    assert lut.shape == s["inverse_response"].shape
    ours = metrics.inverse_crf_rmse(lut, s["inverse_response"])
    cv_lut = s["cv_lut"] if "cv_lut" in s else _opencv(s["images"], s["exposure"])[0]
    cv = metrics.inverse_crf_rmse(cv_lut, s["inverse_response"])
    print(f"\n[{which}] inverse-CRF RMSE per stack {s['names']}\n  torchhdr {_fmt(ours)} median {ours.median():.4f}"
          f"\n  OpenCV   {_fmt(cv)} median {cv.median():.4f}")
    assert ours.median() <= MAX_MEDIAN_CRF_RMSE, (
        f"median inverse-CRF RMSE {ours.median():.4f} > {MAX_MEDIAN_CRF_RMSE}; per stack {_fmt(ours)} "
        f"(OpenCV median {cv.median():.4f})"
    )


def test_merge_psnr_mu_vs_opencv(noisy):
    """The shipped ``merge_debevec`` pipeline and the OpenCV-parity defaults against OpenCV on the same stacks."""
    from torchhdr.pipeline import Pipeline

    s = noisy
    cv = metrics.psnr_mu(s["cv_rad"], s["radiance"])
    rows = {}
    lut = calibration.calibrate_debevec(s["images"], s["exposure"])  # OpenCV-parity defaults: 70 grid, lambda 10
    rows["defaults"] = metrics.psnr_mu(merge.merge_debevec(s["images"], s["exposure"], lut)[0], s["radiance"])
    pipe = Pipeline.from_config("merge_debevec")
    out = pipe({"images": s["images"], "exposure": s["exposure"]})
    rad = out["radiance"]
    assert rad.shape == s["radiance"].shape and bool(torch.isfinite(rad).all())
    rows["pipeline"] = metrics.psnr_mu(rad, s["radiance"])
    report = "\n".join(f"  {k:10s} {_fmt(v)} median {v.median():.2f} dB" for k, v in rows.items())
    print(f"\nPSNR-mu per stack {s['names']}\n{report}\n  {'OpenCV':10s} {_fmt(cv)} median {cv.median():.2f} dB")
    for name, p in rows.items():
        assert bool((p >= MIN_PSNR_MU).all()), f"{name}: PSNR-mu {_fmt(p)} has stacks < {MIN_PSNR_MU} dB"
    # the defaults are OpenCV's settings (same solver, hat vs OpenCV weights): parity within 1 dB
    assert abs(float(rows["defaults"].median() - cv.median())) < 1.0, report
    best = rows["pipeline"]
    assert best.median() >= cv.median(), f"median PSNR-mu {best.median():.2f} < OpenCV {cv.median():.2f} dB\n{report}"
