#!/usr/bin/env python
"""Measure flow.gradient_constancy against its targets (issue 6) and OpenCV baselines.

Cases:
  * synthetic pairs: a natural image (skimage ``chelsea``) as scene radiance (sRGB decoded), a known smooth or
    piecewise-smooth backward flow (max ~10 px), the target rendered as ``radiance(p + w(p))``, both frames through
    a DoRF camera response with an exposure change of ``--stops`` stops and 8-bit quantisation. EPE over the pixels
    whose ``p + w(p)`` lies inside the source (unoccluded), and over those that are also unclipped in both frames.
  * the Middlebury motorcycle stereo pair (``skimage.data.stereo_motorcycle``): reference = left view, source =
    right view re-exposed by ``--stops`` stops through the same DoRF response; true flow ``(-disparity, 0)``; EPE over
    pixels with finite disparity (and split into pixels occluded in the other view and the rest).
  * OpenCV DIS (presets FAST and MEDIUM) and Farneback on the same grey pairs (cv2.optflow / DualTVL1 when present).
  * timings of a ~1 MP pair, eager and (``--compile``) compiled.

Prints a table and writes JSON (``--out``). ``--quick`` runs tiny sizes (used by the test of this script).
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import pathlib
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchhdr.color import srgb_to_linear
from torchhdr.flow import flow_epe, flow_gradient_constancy, warp_flow
from torchhdr.testing.responses import response_dorf

DORF = ROOT.parent / "shared" / "data" / "crf" / "dorf" / "dorf_201_curves.npz"


def _response(index: int):
    if DORF.exists():
        return response_dorf(str(DORF), index)
    from torchhdr.testing.responses import response_gamma

    return response_gamma(2.2)


def _expose(radiance: torch.Tensor, gain: float, response) -> torch.Tensor:
    z = response(torch.clamp(radiance * gain, 0.0, 1.0))
    return torch.round(z * 255.0) / 255.0


def synthetic_flow(kind: str, h: int, w: int, magnitude: float = 10.0) -> torch.Tensor:
    """(1, 2, H, W) backward flow: smooth (sinusoidal + affine) or piecewise smooth (background + moving disc)."""
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    xn, yn = xs / w, ys / h
    if kind == "smooth":
        u = 0.6 * magnitude * torch.sin(2 * math.pi * (0.8 * xn + 0.3 * yn)) + 0.2 * magnitude * (yn - 0.5)
        v = 0.5 * magnitude * torch.cos(2 * math.pi * (0.5 * yn - 0.4 * xn)) + 0.2 * magnitude * (xn - 0.5)
    elif kind == "piecewise":
        u = 0.25 * magnitude * (1 + xn - yn)
        v = -0.2 * magnitude * (xn + 0.5)
        disc = ((xs - 0.6 * w) ** 2 + (ys - 0.45 * h) ** 2) < (0.22 * min(h, w)) ** 2
        u = torch.where(disc, torch.full_like(u, -0.8 * magnitude), u)
        v = torch.where(disc, torch.full_like(v, 0.55 * magnitude), v)
    else:
        raise ValueError(kind)
    return torch.stack([u, v])[None]


def scene_radiance(h: int, w: int) -> torch.Tensor:
    from skimage import data

    img = torch.from_numpy(data.chelsea()).permute(2, 0, 1)[None].double() / 255.0
    img = F.interpolate(img, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
    return srgb_to_linear(img.clamp(0, 1)) + 0.004


def synthetic_pair(kind: str, h: int, w: int, stops: float, response, magnitude: float = 10.0):
    """(source, target, true_flow, unoccluded mask, well-exposed mask), target(p) = source(p + flow(p))."""
    rad = scene_radiance(h, w)
    flow = synthetic_flow(kind, h, w, magnitude)
    rad_t, inside = warp_flow(rad, flow)
    g_src, g_tgt = 0.9 / float(rad.max()), 0.9 / float(rad.max()) * 2.0 ** (-stops)
    src, tgt = _expose(rad, g_src, response), _expose(rad_t, g_tgt, response)
    ok_t = ((tgt > 0.02) & (tgt < 0.98)).all(1, keepdim=True)
    src_w, _ = warp_flow(src, flow)
    ok_s = ((src_w > 0.02) & (src_w < 0.98)).all(1, keepdim=True)
    return src.float(), tgt.float(), flow.float(), inside, inside & ok_s & ok_t


def motorcycle_pair(stops: float, response, scale: float = 1.0):
    from skimage import data

    left, right, disp = data.stereo_motorcycle()
    lt = torch.from_numpy(left).permute(2, 0, 1)[None].double() / 255.0
    rt = torch.from_numpy(right).permute(2, 0, 1)[None].double() / 255.0
    d = torch.from_numpy(np.asarray(disp, dtype=np.float64))[None, None]
    valid = torch.isfinite(d)
    if scale != 1.0:
        h, w = round(lt.shape[-2] * scale), round(lt.shape[-1] * scale)
        lt = F.interpolate(lt, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
        rt = F.interpolate(rt, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
        valid = F.interpolate(valid.double(), size=(h, w), mode="nearest") > 0.5
        d = F.interpolate(torch.where(torch.isfinite(d), d, 0.0), size=(h, w), mode="nearest") * scale
    # re-expose the right view: invert the sRGB-ish encoding with the DoRF response, scale by 2^-stops, re-encode
    lin = torch.from_numpy(np.interp(rt.numpy(), np.linspace(0, 1, 1024),
                                     response.inverse(torch.linspace(0, 1, 1024, dtype=torch.float64)).numpy()))
    src = torch.round(response(torch.clamp(lin * 2.0 ** (-stops), 0, 1)) * 255) / 255
    flow = torch.cat([-d, torch.zeros_like(d)], dim=1)
    flow = torch.where(valid.expand_as(flow), flow, torch.full_like(flow, float("nan")))
    return src.float(), lt.float(), flow.float(), valid


def stereo_occlusions(truth: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(1, 1, H, W) bool: pixels of the reference (left) view not visible in the other view, from the true flow
    ``(-d, 0)``: those mapping outside the frame, and those whose match is covered by a nearer pixel to the right
    (``x' - d(x') <= x - d(x)`` with ``d(x') > d(x) + 1`` for some ``x' > x``). For reporting only."""
    d = torch.where(valid, -torch.nan_to_num(truth[:, :1]), torch.zeros_like(truth[:, :1]))
    w = d.shape[-1]
    x = torch.arange(w, dtype=d.dtype).reshape(1, 1, 1, w)
    target = x - d
    occ = target < 0
    for k in range(1, math.ceil(float(d.max())) + 2):
        if k >= w:
            break
        nearer = torch.zeros_like(occ)
        nearer[..., :-k] = (valid[..., k:] & (target[..., k:] <= target[..., :-k]) & (d[..., k:] > d[..., :-k] + 1))
        occ |= nearer
    return occ & valid


def _grey_u8(x: torch.Tensor) -> np.ndarray:
    g = x[0].mean(0).clamp(0, 1).numpy()
    return np.round(g * 255).astype(np.uint8)


def opencv_flows(src: torch.Tensor, tgt: torch.Tensor) -> dict[str, tuple[torch.Tensor, float]]:
    """Baselines on (target -> source) so that target(p) ~ source(p + flow(p)), as torchhdr's convention."""
    import cv2

    a, b = _grey_u8(tgt), _grey_u8(src)
    out = {}

    def run(name, fn):
        t0 = time.perf_counter()
        f = fn()
        out[name] = (torch.from_numpy(np.ascontiguousarray(f.transpose(2, 0, 1)))[None].float(),
                     time.perf_counter() - t0)

    for preset, pname in ((cv2.DISOPTICAL_FLOW_PRESET_FAST, "fast"), (cv2.DISOPTICAL_FLOW_PRESET_MEDIUM, "medium")):
        run(f"cv2.DIS({pname})", lambda p=preset: cv2.DISOpticalFlow_create(p).calc(a, b, None))
    run("cv2.Farneback", lambda: cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 5, 15, 5, 7, 1.5, 0))
    if hasattr(cv2, "optflow") and hasattr(cv2.optflow, "DualTVL1OpticalFlow_create"):
        run("cv2.DualTVL1", lambda: cv2.optflow.DualTVL1OpticalFlow_create().calc(a, b, None))
    return out


def _time(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stops", type=float, default=2.5, help="exposure change of the synthetic pairs")
    ap.add_argument("--moto-stops", type=float, default=2.0, help="re-exposure of the motorcycle source view")
    ap.add_argument("--dorf", type=int, default=50, help="DoRF curve index")
    ap.add_argument("--size", type=int, nargs=2, default=(240, 360), help="synthetic H W")
    ap.add_argument("--moto-scale", type=float, default=1.0)
    ap.add_argument("--timing-size", type=int, nargs=2, default=(864, 1152), help="H W of the speed test (~1 MP)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--compile", action="store_true", help="also time torch.compile of the SOR solver")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--no-timing", action="store_true", help="skip the 1 MP speed test")
    ap.add_argument("--quick", action="store_true", help="tiny sizes, no timing (for tests)")
    ap.add_argument("--out", type=pathlib.Path, default=None, help="JSON output")
    ap.add_argument("--set", nargs="*", default=[], help="flow arguments key=value (python literals)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    kw = {}
    for item in args.set:
        k, v = item.split("=", 1)
        kw[k] = ast.literal_eval(v)
    if args.quick:
        args.size, args.moto_scale = (64, 96), 0.15
    response = _response(args.dorf)
    results: dict = {"threads": torch.get_num_threads(), "torch": torch.__version__, "args": kw,
                     "response": getattr(response, "name", "gamma"), "rows": []}
    rows = results["rows"]

    def record(case, method, flow, truth, mask, seconds, extra=None):
        epe = float(flow_epe(flow, torch.nan_to_num(truth, nan=float("nan")), mask)[0])
        row = {"case": case, "method": method, "epe": round(epe, 4), "seconds": round(seconds, 3)}
        if extra:
            row.update(extra)
        rows.append(row)
        print(f"{case:28s} {method:22s} EPE {epe:8.3f} px  {seconds:7.2f} s" +
              (f"  {extra}" if extra else ""), flush=True)

    h, w = args.size
    for kind in ("smooth", "piecewise"):
        src, tgt, truth, unocc, good = synthetic_pair(kind, h, w, args.stops, response)
        t0 = time.perf_counter()
        flow = flow_gradient_constancy(src, tgt, **kw)
        dt = time.perf_counter() - t0
        case = f"synthetic-{kind} {args.stops:g} stops"
        record(case, "torchhdr", flow, truth, unocc, dt,
               {"epe_well_exposed": round(float(flow_epe(flow, truth, good)[0]), 4),
                "well_exposed_fraction": round(float(good.float().mean()), 3)})
        for name, (f, sec) in opencv_flows(src, tgt).items():
            record(case, name, f, truth, unocc, sec, {"epe_well_exposed": round(float(flow_epe(f, truth, good)[0]), 4)})

    src, tgt, truth, valid = motorcycle_pair(args.moto_stops, response, args.moto_scale)
    t0 = time.perf_counter()
    flow = flow_gradient_constancy(src, tgt, **kw)
    dt = time.perf_counter() - t0
    case = f"motorcycle {args.moto_stops:g} stops x{args.moto_scale:g}"
    occ = stereo_occlusions(truth, valid)

    def split(f):
        return {"epe_unoccluded": round(float(flow_epe(f, truth, valid & ~occ)[0]), 4),
                "epe_occluded": round(float(flow_epe(f, truth, occ)[0]), 4),
                "occluded_fraction": round(float(occ.sum() / valid.sum().clamp(min=1)), 4)}

    record(case, "torchhdr", flow, truth, valid, dt, split(flow))
    for name, (f, sec) in opencv_flows(src, tgt).items():
        record(case, name, f, truth, valid, sec, split(f))

    if not (args.quick or args.no_timing):
        th, tw = args.timing_size
        s1, t1, *_ = synthetic_pair("smooth", th, tw, args.stops, response)
        flow_gradient_constancy(s1[..., :64, :64], t1[..., :64, :64], **kw)  # warm-up
        eager = _time(lambda: flow_gradient_constancy(s1, t1, **kw), args.repeat)
        results["timing"] = {"size": [th, tw], "megapixels": th * tw / 1e6, "eager_s": [round(x, 2) for x in eager]}
        print(f"timing {th}x{tw} eager: {[round(x, 2) for x in eager]} s", flush=True)
        if args.compile:
            ckw = dict(kw, compile=True)
            t0 = time.perf_counter()
            fc = flow_gradient_constancy(s1, t1, **ckw)
            first = time.perf_counter() - t0
            comp = _time(lambda: flow_gradient_constancy(s1, t1, **ckw), args.repeat)
            fe = flow_gradient_constancy(s1, t1, **kw)
            diff = float((fc - fe).abs().max())
            results["timing"].update({"compiled_first_s": round(first, 2), "compiled_s": [round(x, 2) for x in comp],
                                      "compiled_vs_eager_max_abs_px": diff})
            print(f"timing compiled: first {first:.1f} s, then {[round(x, 2) for x in comp]} s; "
                  f"max |compiled - eager| = {diff:.2e} px", flush=True)
    if args.out:
        args.out.write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
