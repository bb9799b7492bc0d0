"""scripts/eval_calibration.py --quick: both protocols run, the JSON holds every protocol x method x noise row, the
dynamic protocol's moving objects cover >= 20% of the pixels, the targets are reported, and the PNG plot exists."""

import json
import math
import pathlib
import subprocess
import sys

import pytest
import torch

REPO = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "eval_calibration.py"

# methods that exist in the tree and must run cleanly on both protocols (others are checked for structure only)
CORE = {"torchhdr debevec", "torchhdr debevec s300 l30", "torchhdr robertson", "torchhdr mitsunaga_nayar",
        "opencv debevec", "opencv robertson", "opencv robertson gaps filled"}


def _load_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("eval_calibration", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_align_crop_removes_known_shifts():
    """The dynamic protocol's alignment: cropped frames of a shaken static scene show the same reference pixels."""
    from torchhdr.testing import synthetic_stack

    ev = _load_script()
    shifts = torch.tensor([[[3, -2], [-4, 4], [0, 0], [4, 1], [-1, -4]]])
    kw = {"height": 24, "width": 32, "channels": 1, "exposures": list(ev.EXPOSURES), "response": "linear",
          "bits": None, "generator": 5, "dtype": torch.float64}
    shaken = synthetic_stack(shifts=shifts, **kw)
    still = synthetic_stack(**kw)
    out = ev.align_crop(shaken.images[0], shaken.shifts[0], 4)
    assert out.shape == (5, 1, 16, 24)
    # window origin (max dx, max dy) = (4, 4) in the reference view, for every frame
    torch.testing.assert_close(out, still.images[0, :, :, 4:20, 4:28], atol=1e-14, rtol=0)  # float64 round-off
    assert not torch.allclose(ev.align_crop(shaken.images[0], torch.zeros_like(shaken.shifts[0]), 4),
                              still.images[0, :, :, 4:20, 4:28])  # the shifts matter


def test_eval_calibration_quick(data_dir, tmp_path):
    pytest.importorskip("cv2")
    if not (data_dir / "crf" / "dorf" / "dorf_201_curves.npz").exists():
        pytest.skip("DoRF curves missing from the shared data")
    out_json, out_png = tmp_path / "tmp.json", tmp_path / "tmp.png"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--threads", "1", "--json", str(out_json), "--plot", str(out_png)],
        capture_output=True, text=True, timeout=600, cwd=REPO, check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "median" in proc.stdout and "p90" in proc.stdout
    payload = json.loads(out_json.read_text())
    assert payload["protocols"] == ["static", "dynamic"]
    rows = payload["rows"]
    noises = payload["noises"]
    assert noises == [0.0, 0.01] and len(payload["curves"]) == 6
    assert payload["static"]["distributions"] == ["loguniform"]
    dyn = payload["dynamic"]
    assert dyn["aligned"] == [40, 56] and dyn["shake"] == 4
    cov = dyn["covered_fraction"]
    assert cov["min_per_frame"] >= 0.2, cov  # large moving objects: >= 20% of the pixels of every stack
    assert cov["mean_per_frame"] <= cov["mean_union"] <= 1.0
    assert f"{cov['mean_per_frame']:.1%}" in proc.stdout  # the covered fraction is printed
    methods = set(payload["methods"])
    assert CORE <= methods
    keyed = {(r["protocol"], r["method"], r["noise"]): r for r in rows}
    assert len(keyed) == len(rows) == 2 * len(methods) * len(noises)
    for proto in ("static", "dynamic"):
        for m in methods:
            for n in noises:
                r = keyed[(proto, m, n)]
                assert 0.0 <= r["non_monotone"] <= 1.0 and 0.0 <= r["non_finite"] <= 1.0
                assert r["distribution"] == ("loguniform" if proto == "static" else "procedural")
                if m not in CORE:
                    continue
                assert r["error"] is None and r["failed_stacks"] == 0, (proto, m, n, r["error"])
                if m == "opencv robertson":
                    # OpenCV's Robertson returns NaN at unobserved levels: a missing median must come from those
                    if r["median"] is None:
                        assert r["non_finite"] >= 0.5
                    continue
                assert r["non_finite"] == 0.0, (proto, m, n)
                assert r["median"] is not None and r["p90"] is not None, (proto, m, n)
                assert math.isfinite(r["median"]) and math.isfinite(r["p90"]) and 0 <= r["median"] <= r["p90"]
    # pooled rows per protocol x method (seed 001 Fig. 1 / 2)
    summary = {(s["protocol"], s["method"]): s for s in payload["summary"]}
    assert set(summary) == {(p, m) for p in ("static", "dynamic") for m in methods}
    assert all(s["stacks"] == 2 * len(payload["curves"]) for s in summary.values())
    # the properties the evaluation exists to show: noise-free torchhdr Debevec recovers the DoRF curves closely
    # on static stacks, and the moving objects of the dynamic protocol make it clearly worse
    static_err = keyed[("static", "torchhdr debevec", 0.0)]["median"]
    assert static_err < 0.02
    assert keyed[("dynamic", "torchhdr debevec", 0.0)]["median"] > 2 * static_err
    # one line per issue-3 target, with a status
    targets = payload["targets"]
    assert len(targets) == 4 and {t["status"] for t in targets} <= {"pass", "fail", "skipped"}
    assert proc.stdout.count("target ") >= 4
    assert all(t["status"] == "skipped" for t in targets if "badki" in t["target"]) == ("torchhdr badki" not in methods)
    assert out_png.exists() and out_png.stat().st_size > 1000
    from PIL import Image

    with Image.open(out_png) as im:
        assert im.size[0] >= 900 and im.size[1] > 300  # one panel per protocol


def test_eval_calibration_single_protocol(data_dir, tmp_path):
    pytest.importorskip("cv2")
    if not (data_dir / "crf" / "dorf" / "dorf_201_curves.npz").exists():
        pytest.skip("DoRF curves missing from the shared data")
    out_json = tmp_path / "dyn.json"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--protocol", "dynamic", "--curves", "2", "--threads", "1",
         "--methods", "torchhdr robertson,opencv debevec", "--json", str(out_json)],
        capture_output=True, text=True, timeout=600, cwd=REPO, check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    payload = json.loads(out_json.read_text())
    assert payload["protocols"] == ["dynamic"] and "static" not in payload and len(payload["curves"]) == 2
    assert {r["protocol"] for r in payload["rows"]} == {"dynamic"}
    assert payload["methods"] == ["torchhdr robertson", "opencv debevec"]  # --methods filter
