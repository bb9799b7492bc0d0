#!/usr/bin/env python
"""Accuracy of every merge weighting on synthetic static stacks with known radiance and Poisson-Gaussian noise.

Usage::

    python scripts/eval_weights.py [--size 96x128] [--frames 5] [--stops 1] [--seeds 3] [--merge linear]
                                   [--json out.json] [--quick] [--threads 2]

Protocol: :func:`torchhdr.testing.synthetic_stack` renders the procedural HDR scene (smooth gradients, coloured
blobs, sharp panels, texture, a dark shadow and a clipped light source) through the gamma-2.2 response into
``--frames`` exposures ``--stops`` apart, 8-bit, with sensor noise ``X' = X + sqrt(shot^2 X + read^2) e`` (``X`` the
sensor exposure, saturating at 1) at three levels:

=======  ======  =======  ==============================================
level    shot    read     roughly
=======  ======  =======  ==============================================
low      0.005   0.0005   40,000 e- full well, 2 e- read noise
medium   0.02    0.002    2,500 e- full well, 5 e- read noise
high     0.06    0.006    280 e- full well (small pixels / high ISO)
=======  ======  =======  ==============================================

Every stack is merged with every weighting of :data:`torchhdr.merge.MERGE_WEIGHTS` (``--merge``: linear, debevec or
robertson), given the true inverse response and, for the noise-based weightings (tsin, kirk_andersen, granados),
the true noise parameters ``gain = shot^2, read = read`` in the units of the normalised response. Score: PSNR-L
(:func:`torchhdr.metrics.psnr_l`: least-squares scale, peak = reference maximum) against the true radiance, on
pixels that are ``valid`` for every weighting (all weightings see the same pixels), averaged over ``--seeds``
stacks. Prints a table (dB, rows = weightings, columns = noise levels) and writes JSON with the per-seed values.

The default bracket is five frames one stop apart (seed 001's protocol), so most pixels are seen unclipped by two
to four frames and the weighting decides how they are combined. With frames two stops apart most pixels have one
well-exposed frame and every weighting gets close to the others (measured: granados - hat = +0.5 dB at high noise).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from torchhdr.merge import (
    MERGE_WEIGHTS,
    NOISE_WEIGHTS,
    merge_debevec,
    merge_linear,
    merge_robertson,
)
from torchhdr.metrics import psnr_l
from torchhdr.testing import synthetic_stack

#: (name, shot, read)
NOISE_LEVELS = (("low", 0.005, 0.0005), ("medium", 0.02, 0.002), ("high", 0.06, 0.006))
MERGES = {"linear": merge_linear, "debevec": merge_debevec, "robertson": merge_robertson}


def evaluate(*, height: int = 96, width: int = 128, frames: int = 5, stops: float = 1.0, seeds: int = 3,
             merge: str = "linear", weights=MERGE_WEIGHTS, levels=NOISE_LEVELS) -> dict:
    """Run the protocol; returns ``{"psnr": {weighting: {level: mean dB}}, "per_seed": ..., "config": ...}``."""
    fn = MERGES[merge]
    per_seed: dict[str, dict[str, list[float]]] = {w: {lv[0]: [] for lv in levels} for w in weights}
    for name, shot, read in levels:
        noise = {"gain": shot * shot, "read": read}
        for seed in range(seeds):
            s = synthetic_stack(height=height, width=width, frames=frames, stops=stops, noise=(shot, read), bits=8,
                                generator=1000 + seed, dtype=torch.float64)
            results = {}
            common = torch.ones_like(s.radiance[:, :1], dtype=torch.bool)
            for w in weights:
                kw = {"noise": noise} if w in NOISE_WEIGHTS else {}
                rad, valid = fn(s.images, s.exposure, s.inverse_response, weights=w, **kw)
                results[w] = rad
                common &= valid
            for w in weights:
                per_seed[w][name].append(float(psnr_l(results[w], s.radiance, common)[0]))
    psnr = {w: {lv: sum(v) / len(v) for lv, v in d.items()} for w, d in per_seed.items()}
    return {
        "psnr": psnr,
        "per_seed": per_seed,
        "config": {"height": height, "width": width, "frames": frames, "stops": stops, "seeds": seeds,
                   "merge": merge, "levels": [list(lv) for lv in levels], "bits": 8, "response": "gamma"},
    }


def table(result: dict) -> str:
    levels = [lv[0] for lv in result["config"]["levels"]]
    lines = [f"PSNR-L (dB), merge.{result['config']['merge']}, mean over {result['config']['seeds']} seed(s)",
             f"{'weighting':18s}" + "".join(f"{lv:>10s}" for lv in levels)]
    for w, row in result["psnr"].items():
        lines.append(f"{w:18s}" + "".join(f"{row[lv]:10.2f}" for lv in levels))
    hi = levels[-1]
    best = max(result["psnr"], key=lambda w: result["psnr"][w][hi])
    if "granados" in result["psnr"] and "hat" in result["psnr"]:
        gain = result["psnr"]["granados"][hi] - result["psnr"]["hat"][hi]
        note = " (merge.robertson scales value weightings by t^2: 'hat' is hat * t^2 here)" if (
            result["config"]["merge"] == "robertson") else ""
        lines.append(f"best at {hi} noise: {best}; granados - hat = {gain:+.2f} dB (target >= +1 dB, lowest error)"
                     + note)
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", default="96x128", help="HxW (default 96x128)")
    p.add_argument("--frames", type=int, default=5)
    p.add_argument("--stops", type=float, default=1.0, help="spacing in stops (default 1, as seed 001's brackets)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--merge", choices=sorted(MERGES), default="linear")
    p.add_argument("--json", help="write the results here")
    p.add_argument("--quick", action="store_true", help="32x48, one seed (smoke test)")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    h, w = (int(v) for v in args.size.lower().split("x"))
    seeds = args.seeds
    if args.quick:
        h, w, seeds = 32, 48, 1
    t0 = time.perf_counter()
    result = evaluate(height=h, width=w, frames=args.frames, stops=args.stops, seeds=seeds, merge=args.merge)
    result["seconds"] = round(time.perf_counter() - t0, 2)
    print(table(result))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
