#!/usr/bin/env python
"""Measure the deghosting merges against ground truth (issues 6 and 7): PSNR-mu of the radiance, whole image and
inside the motion masks.

Protocol (one stack per seed, all methods on the same stacks):
  * ``synthetic_stack(frames=3, stops=2, moving_objects=3, object_scale=1.5, scale=8, noise=(0.01, 0.002), bits=8)``
    through a DoRF camera response (curve ``seed * 7 % 201``), with hand-held shake: random integer shifts of up to
    ``--shake`` px per non-reference frame. With ``scale=8`` the middle (reference) frame is saturated on about a
    quarter of the pixels, and about 10% of the pixels are both saturated in the reference and covered by a moving
    object in some frame: where the reference cannot tell what is there.
  * ground truth: the reference view's radiance; motion mask: pixels covered by a moving object in some frame (in
    the reference grid: ``~masks.all(frames)`` of the returned per-frame static masks, which are False where an
    object covers the point in that frame or in the reference).
  * the true inverse response is given to every method (deghosting is measured, not calibration).

Methods:
  * ``plain``: merge.debevec (hat weights), no alignment;
  * ``mtb``: align.mtb shifts, warp with valid masks, merge.debevec;
  * ``rejection``: merge.flow without flow (consistency weights only, no motion compensation);
  * ``flow``: flow.gradient_constancy (``FLOW_ARGS``; its coarse-to-fine search also absorbs the shake),
    merge.flow (Kang-style consistency weights, best consistent frame where the reference is clipped);
  * ``flow_fb``: ``flow`` plus flow.consistency (forward-backward) masks given to merge.flow (not in the default
    list: one more flow solve; on this protocol it rejects more good pixels than ghosts, about -0.3 dB);
  * ``mtb_flow``: align.mtb + warp first, then ``flow`` on the aligned stack (the deghost_flow.yaml recipe);
  * ``sen2012``: deghost.sen2012 (patch-based synthesis), when available.

MTB is a poor first step on this protocol: the long frame is about half saturated and the objects are large, so
its bitmaps lock onto the wrong motion (0 of 8 stacks exactly aligned at 128x176); the table shows what that costs.

Metrics (torchhdr.metrics, DESIGN.md section 7): PSNR-mu (mu = 5000 after least-squares scaling, peak = reference
max) over all pixels, inside the motion mask, and outside it; PSNR-L over all pixels. Pixels within ``--shake`` px of
the border are excluded (no method can know them for every frame). Prints a table (mean over stacks) and writes JSON
(``--out``). ``--quick`` runs tiny sizes (used by the test of this script).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchhdr.align import align_mtb, warp
from torchhdr.flow import flow_to_reference
from torchhdr.merge import merge_debevec, merge_flow
from torchhdr.metrics import psnr_l, psnr_mu
from torchhdr.testing import synthetic_stack
from torchhdr.testing.responses import response_dorf, response_gamma

DORF = ROOT.parent / "shared" / "data" / "crf" / "dorf" / "dorf_201_curves.npz"

#: flow settings used by the ``flow`` method (the deghost_flow.yaml pipeline uses the same)
FLOW_ARGS = {"warps": 5, "fixed_point_iterations": 3, "sor_iterations": 10, "gamma": 0.5}


def make_scene(seed: int, height: int, width: int, shake: int):
    """One dynamic stack of the protocol (see the module docstring)."""
    g = torch.Generator().manual_seed(10_000 + seed)
    response = response_dorf(str(DORF), seed * 7 % 201) if DORF.exists() else response_gamma(2.2)
    shifts = torch.randint(-shake, shake + 1, (1, 3, 2), generator=g) if shake > 0 else torch.zeros(1, 3, 2,
                                                                                                     dtype=torch.long)
    shifts[:, 1] = 0
    return synthetic_stack(batch=1, frames=3, height=height, width=width, stops=2.0, moving_objects=3,
                           object_scale=1.5, scale=8.0, noise=(0.01, 0.002), bits=8, response=response,
                           shifts=shifts, generator=seed)


def _aligned(s):
    shifts = align_mtb(s.images)
    images, mask = warp(s.images, shifts, transform="shifts")
    return images, mask


def method_plain(s):
    rad, _ = merge_debevec(s.images, s.exposure, s.inverse_response)
    return rad


def method_mtb(s):
    images, mask = _aligned(s)
    rad, _ = merge_debevec(images, s.exposure, s.inverse_response, mask)
    return rad


def method_flow(s):
    flow = flow_to_reference(s.images, **FLOW_ARGS)
    rad, _ = merge_flow(s.images, s.exposure, s.inverse_response, flow)
    return rad


def method_mtb_flow(s):
    images, mask = _aligned(s)
    flow = flow_to_reference(images, **FLOW_ARGS)
    rad, _ = merge_flow(images, s.exposure, s.inverse_response, flow, mask)
    return rad


def method_flow_fb(s):
    from torchhdr.flow import flow_consistency

    flow = flow_to_reference(s.images, **FLOW_ARGS)
    consistent = flow_consistency(s.images, flow, **FLOW_ARGS)
    rad, _ = merge_flow(s.images, s.exposure, s.inverse_response, flow, consistent)
    return rad


def method_rejection(s):
    rad, _ = merge_flow(s.images, s.exposure, s.inverse_response)
    return rad


def method_sen2012(s):
    from torchhdr.deghost import deghost_sen2012

    rad, _ = deghost_sen2012(s.images, s.exposure, s.inverse_response)
    return rad


METHODS = {"plain": method_plain, "mtb": method_mtb, "rejection": method_rejection, "flow": method_flow,
           "flow_fb": method_flow_fb, "mtb_flow": method_mtb_flow, "sen2012": method_sen2012}


def _available(names):
    out = []
    for name in names:
        if name == "sen2012":
            try:
                from torchhdr.deghost import deghost_sen2012  # noqa: F401
            except ImportError:
                print("sen2012: torchhdr.deghost.deghost_sen2012 not available, skipped")
                continue
        out.append(name)
    return out


def evaluate(s, rad: torch.Tensor, border: int) -> dict:
    truth = s.radiance.to(torch.float64)
    est = rad.to(torch.float64)
    b, c, h, w = truth.shape
    inner = torch.zeros(b, 1, h, w, dtype=torch.bool)
    inner[..., border:h - border, border:w - border] = True
    moving = (~s.masks.all(dim=1)) & inner
    static = (~moving) & inner
    ex = lambda m: m.expand(b, c, h, w)
    return {
        "psnr_mu": float(psnr_mu(est, truth, mask=ex(inner))[0]),
        "psnr_mu_moving": float(psnr_mu(est, truth, mask=ex(moving))[0]) if bool(moving.any()) else float("nan"),
        "psnr_mu_static": float(psnr_mu(est, truth, mask=ex(static))[0]),
        "psnr_l": float(psnr_l(est, truth, ex(inner))[0]),
        "moving_fraction": float(moving.double().mean()),
        "saturated_moving_fraction": float(((s.images[:, 1] >= 254.5 / 255).any(1, keepdim=True) & moving)
                                           .double().mean()),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--stacks", type=int, default=8, help="number of stacks (seeds 0..K-1)")
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--shake", type=int, default=4, help="max hand-held shift of the non-reference frames (px)")
    p.add_argument("--methods", default="plain,mtb,rejection,flow,mtb_flow,sen2012")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", default=None, help="JSON output path")
    p.add_argument("--quick", action="store_true", help="tiny sizes (2 stacks of 48x64) for the script's test")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.quick:
        args.stacks, args.height, args.width, args.shake = 2, 48, 64, 2
    names = [m for m in args.methods.split(",") if m]
    unknown = [m for m in names if m not in METHODS]
    if unknown:
        p.error(f"unknown method(s) {unknown}; choose from {sorted(METHODS)}")
    names = _available(names)
    rows: dict[str, list[dict]] = {m: [] for m in names}
    for seed in range(args.stacks):
        s = make_scene(seed, args.height, args.width, args.shake)
        for m in names:
            t0 = time.perf_counter()
            rad = METHODS[m](s)
            r = evaluate(s, rad, args.shake)
            r["seconds"] = time.perf_counter() - t0
            r["seed"] = seed
            rows[m].append(r)
    keys = ("psnr_mu", "psnr_mu_moving", "psnr_mu_static", "psnr_l", "seconds")
    summary = {m: {k: sum(r[k] for r in rs) / len(rs) for k in keys} for m, rs in rows.items()}
    first = next(iter(rows.values()))
    cov = sum(r["moving_fraction"] for r in first) / len(first)
    sat = sum(r["saturated_moving_fraction"] for r in first) / len(first)
    print(f"{args.stacks} stacks {args.height}x{args.width}, N = 3, shake {args.shake} px: moving {cov:.1%} of "
          f"pixels, saturated in the reference and moving {sat:.1%}")
    print(f"{'method':10s} {'PSNR-mu':>8s} {'moving':>8s} {'static':>8s} {'PSNR-L':>8s} {'s/stack':>8s}")
    for m, v in summary.items():
        print(f"{m:10s} {v['psnr_mu']:8.2f} {v['psnr_mu_moving']:8.2f} {v['psnr_mu_static']:8.2f} "
              f"{v['psnr_l']:8.2f} {v['seconds']:8.2f}")
    for flow_method in ("flow", "mtb_flow"):
        if flow_method in summary:
            for base, need in (("plain", 5.0), ("mtb", 0.0)):
                if base in summary:
                    gain = summary[flow_method]["psnr_mu"] - summary[base]["psnr_mu"]
                    verdict = "pass" if gain > need else "MISS"
                    print(f"issue 6 target: {flow_method} above {base} by > {need:g} dB: {gain:+.2f} dB ({verdict})")
    if "sen2012" in summary:
        for base in ("plain", "flow"):
            if base in summary:
                gain = summary["sen2012"]["psnr_mu"] - summary[base]["psnr_mu"]
                verdict = "pass" if gain > 0 else "MISS"
                print(f"issue 7 target: sen2012 above {base}: {gain:+.2f} dB ({verdict})")
    if args.out:
        out = pathlib.Path(args.out)
        out.write_text(json.dumps({"args": vars(args), "summary": summary, "stacks": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
