"""scripts/eval_deghost.py runs (quick mode) and reports what it measures."""

from __future__ import annotations

import importlib.util
import json
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("eval_deghost", ROOT / "scripts" / "eval_deghost.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quick_run_writes_a_summary_and_deghosting_helps_inside_the_motion_mask(tmp_path, capsys):
    mod = _load()
    out = tmp_path / "deghost.json"
    assert mod.main(["--quick", "--methods", "plain,rejection,flow", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    summary = report["summary"]
    assert set(summary) == {"plain", "rejection", "flow"}
    assert len(report["stacks"]["flow"]) == 2
    # the consistency weights remove the ghosts that the plain merge shows where objects moved
    assert summary["rejection"]["psnr_mu_moving"] > summary["plain"]["psnr_mu_moving"] + 3.0
    assert summary["flow"]["psnr_mu_moving"] > summary["plain"]["psnr_mu_moving"] + 3.0
    text = capsys.readouterr().out
    assert "issue 6 target: flow above plain" in text


def test_scene_has_a_saturated_reference_where_objects_move():
    mod = _load()
    s = mod.make_scene(0, 64, 96, 2)
    moving = ~s.masks.all(dim=1)
    saturated = (s.images[:, 1] >= 254.5 / 255).any(1, keepdim=True)
    assert float(moving.double().mean()) > 0.15
    assert float((saturated & moving).double().mean()) > 0.02
    assert s.shifts[0, 1].tolist() == [0, 0]
