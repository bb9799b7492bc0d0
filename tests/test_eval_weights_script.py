"""scripts/eval_weights.py: the protocol runs, writes JSON with every weighting and noise level."""

from __future__ import annotations

import importlib.util
import json
import pathlib

import torch

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "eval_weights.py"


def _load():
    spec = importlib.util.spec_from_file_location("eval_weights", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_eval_weights_quick_table_and_json(tmp_path, capsys):
    mod = _load()
    threads = torch.get_num_threads()
    try:
        assert mod.main(["--quick", "--threads", "1", "--json", str(tmp_path / "w.json")]) == 0
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    assert "PSNR-L (dB)" in out and "granados - hat" in out
    res = json.loads((tmp_path / "w.json").read_text())
    from torchhdr.merge import MERGE_WEIGHTS

    assert set(res["psnr"]) == set(MERGE_WEIGHTS)
    for row in res["psnr"].values():
        assert set(row) == {"low", "medium", "high"}
        assert row["low"] > row["medium"] > row["high"] > 25  # more noise, more error; all finite and sane


def test_eval_weights_granados_best_at_high_noise_small():
    """The target on a reduced protocol (48x64, one seed, linear merge): granados has the lowest error at high
    noise. Measured: granados 46.16, kirk_andersen 46.09, madden 45.48, hat 44.75, mann_picard 44.25 dB. (The full
    protocol, 96x128 and 3 seeds, is measured by running the script: +1.23 dB over the hat.)"""
    mod = _load()
    res = mod.evaluate(height=48, width=64, seeds=1, weights=("hat", "mann_picard", "kirk_andersen", "granados",
                                                              "madden"), levels=mod.NOISE_LEVELS[2:])
    high = {w: v["high"] for w, v in res["psnr"].items()}
    assert max(high, key=high.get) == "granados", high
    assert high["granados"] > high["hat"] + 0.5, high
