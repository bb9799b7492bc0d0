"""scripts/eval_flow.py runs end to end (tiny sizes) and reports torchhdr and OpenCV rows."""

from __future__ import annotations

import importlib.util
import json
import math
import pathlib

import pytest

SCRIPT = pathlib.Path(__file__).resolve().parents[2] / "scripts" / "eval_flow.py"


def test_quick_run_writes_rows(tmp_path):
    pytest.importorskip("cv2")
    pytest.importorskip("skimage")
    spec = importlib.util.spec_from_file_location("eval_flow", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "flow.json"
    try:
        res = mod.main(["--quick", "--out", str(out)])
    except OSError as exc:  # skimage's motorcycle pair may need a download
        pytest.skip(f"data unavailable: {exc}")
    assert json.loads(out.read_text())["rows"] == res["rows"]
    methods = {(r["case"].split()[0], r["method"]) for r in res["rows"]}
    for case in ("synthetic-smooth", "synthetic-piecewise", "motorcycle"):
        assert (case, "torchhdr") in methods and (case, "cv2.DIS(medium)") in methods
    for r in res["rows"]:
        assert math.isfinite(r["epe"]) and r["epe"] >= 0
    smooth = [r for r in res["rows"] if r["case"].startswith("synthetic-smooth") and r["method"] == "torchhdr"][0]
    assert smooth["epe"] < 1.0  # the true flows reach ~10 px: zero or wrong-signed flow is far off
