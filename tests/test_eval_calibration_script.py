"""scripts/eval_calibration.py --quick: runs, writes a JSON table with every method x noise row and a PNG plot."""

import json
import math
import pathlib
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "eval_calibration.py"


def test_eval_calibration_quick(data_dir, tmp_path):
    pytest.importorskip("cv2")
    if not (data_dir / "crf" / "dorf" / "dorf_201_curves.npz").exists():
        pytest.skip("DoRF curves missing from the shared data")
    out_json, out_png = tmp_path / "tmp.json", tmp_path / "tmp.png"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--json", str(out_json), "--plot", str(out_png)],
        capture_output=True, text=True, timeout=120, cwd=REPO, check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "median" in proc.stdout and "p90" in proc.stdout
    payload = json.loads(out_json.read_text())
    rows = payload["rows"]
    noises = payload["noises"]
    assert noises == [0.0, 0.01] and payload["distributions"] == ["loguniform"] and len(payload["curves"]) == 6
    methods = {r["method"] for r in rows}
    expected = {"torchhdr debevec", "torchhdr debevec s300 l30", "torchhdr robertson", "torchhdr mitsunaga_nayar",
                "opencv debevec", "opencv robertson", "opencv robertson gaps filled"}
    assert expected <= methods
    keyed = {(r["method"], r["noise"]): r for r in rows}
    for m in methods:
        for n in noises:
            r = keyed[(m, n)]
            assert r["error"] is None and r["failed_stacks"] == 0, (m, n, r["error"])
            assert 0.0 <= r["non_monotone"] <= 1.0 and 0.0 <= r["non_finite"] <= 1.0
            if m == "opencv robertson":
                # OpenCV's Robertson returns NaN at unobserved levels: a missing median must come from those failures
                if r["median"] is None:
                    assert r["non_finite"] >= 0.5
                continue
            assert r["non_finite"] == 0.0, (m, n)
            assert r["median"] is not None and r["p90"] is not None, (m, n)
            assert math.isfinite(r["median"]) and math.isfinite(r["p90"]) and 0 <= r["median"] <= r["p90"]
    # the property the evaluation exists to show: noise-free torchhdr Debevec recovers the DoRF curves closely
    assert keyed[("torchhdr debevec", 0.0)]["median"] < 0.02
    assert out_png.exists() and out_png.stat().st_size > 1000
    from PIL import Image

    with Image.open(out_png) as im:
        assert im.size[0] > 300 and im.size[1] > 200
