#!/usr/bin/env python
"""Accuracy of camera-response calibration on synthetic stacks (seed 001, section 4.1: static and dynamic protocol).

Usage::

    python scripts/eval_calibration.py [--protocol {static,dynamic,both}] [--curves N] [--quick]
                                       [--json out.json] [--plot cum.png] [--size 64] [--dynamic-size 96x128]
                                       [--shake 8] [--objects 3] [--object-scale 1.75] [--methods a,b]
                                       [--seed 0] [--threads 2]

Common to both protocols (after Badki et al., ICCP 2015, seed 001 section 4.1): one of the 201 DoRF curves
(``crf/dorf/dorf_201_curves.npz``) per stack, five exposures a stop apart ``t = 0.0625, 0.125, 0.25, 0.5, 1``,
Gaussian noise of std in {0, 0.0025, 0.005, 0.0075, 0.01} added after the response, 8-bit rounding, clip to [0, 1];
stacks are single channel ``(B, N=5, C=1, H, W)``, batched over the curves.

*Static* protocol: irradiance samples ``E`` per stack (``H x W`` samples, laid out as an image; calibration only needs
grid sampling, not spatial structure) from three distributions: ``loguniform`` (``log2 E`` uniform in [-7, 1]),
``uniform`` (``E`` uniform in [0, 1]) and ``hdr`` (luminance of the real HDR image ``exr/ScanLines/Desk.exr``,
normalised by its 99th percentile, pixels drawn at random per stack). Pixel value
``Z = clip(q8(f(clip(E t)) + n))``.

*Dynamic* protocol (distribution ``procedural``): ``torchhdr.testing.synthetic_stack`` renders a procedural textured
HDR scene (``96 x 128`` by default) through the stack's DoRF curve (``response_dorf``), noise-free and unquantised,
with

* camera shake: a random integer shift ``(dx, dy)`` in ``[-shake, shake]^2`` (default 8 px) for every frame but the
  reference (the middle one), and
* large moving objects: ``--objects`` (3) textured rectangles / discs scaled by ``--object-scale`` (1.75, i.e.
  half-widths of 14-26% of ``min(H, W)``), moving 5-9% of ``min(H, W)`` per frame (with the defaults they cover
  about 41% of the pixels per frame on average and at least 22% in every one of the 201 stacks). The covered
  fraction is measured from the returned motion masks (False where an object covers the pixel in that frame or in
  the reference) and printed: per frame (mean, and the minimum over stacks) and in some frame (union over frames).

Global camera motion is removed before calibration, for every method alike, as in the paper ("we remove the global
camera motion in each image stack by homography and use the aligned images as input to all the other approaches"):
here with the known integer shifts, by cropping every frame to the region of the reference view seen by all frames,
a fixed ``(H - 2 shake) x (W - 2 shake)`` window. The moving objects remain: they are what the protocol tests. Then
the same noise model as the static protocol is applied to the aligned frames (Gaussian noise after the response,
8-bit rounding, clip).

Methods (a table, ``TORCH_METHODS``, easy to extend): torchhdr ``calibrate_debevec`` (defaults, and
``samples=300, smoothness=30``), ``calibrate_robertson``, ``calibrate_mitsunaga_nayar``, and when they can be imported
``calibrate_grossberg_nayar``, ``calibrate_lee``, ``calibrate_badki`` (each ``f(images, exposure) -> (B, C, 256)``);
OpenCV ``createCalibrateDebevec`` / ``createCalibrateRobertson`` (defaults) on the same stacks (uint8 BGR replicate
of the grey frames, one channel of the result). A method that cannot be imported is skipped with a printed note.
OpenCV's Robertson returns NaN at pixel levels that never occur in the stack (0/0 in its level average), which makes
it fail on most small stacks; it is reported as is, plus a row "opencv robertson gaps filled" where those levels
are linearly interpolated from the observed ones (ends held).

Metric: ``torchhdr.metrics.inverse_crf_rmse`` against the true inverse response (``.inverse_lut(256)``). Reported per
protocol x method x noise x distribution, and pooled per protocol x method (all noise levels and distributions, as
seed 001 Fig. 1 / 2): median and 90th-percentile RMSE over the stacks, the fraction of non-monotone estimates (any
decreasing step) and the fraction of non-finite estimates (counted as RMSE = inf; quantiles use the "higher" rule
so a failure is never interpolated away). A method that raises on the batch is rerun stack by stack; stacks that
still raise count as non-finite, and the row records the first error and the number of failed stacks. One line per
issue-3 target is printed (static median <= 0.01 for Badki and Lee at every noise level and distribution; dynamic
Badki median <= 0.02 and <= half of the medians of Debevec, Robertson and OpenCV's Debevec / Robertson (gaps filled)
at every noise level). The plot shows the cumulative RMSE curves (fraction of stacks with RMSE <= x), one panel per
protocol.

``--quick`` (for the test): 6 curves (unless ``--curves``), noise {0, 0.01}; static: the ``loguniform`` distribution,
32 x 32; dynamic: 48 x 64 frames, shake 4 px (40 x 56 after alignment).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import math
import pathlib
import sys
import time

import numpy as np
import torch

REPO = pathlib.Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
DORF = DATA / "crf" / "dorf" / "dorf_201_curves.npz"
HDR_IMAGE = DATA / "exr" / "ScanLines" / "Desk.exr"
EXPOSURES = (0.0625, 0.125, 0.25, 0.5, 1.0)
NOISES = (0.0, 0.0025, 0.005, 0.0075, 0.01)
DISTRIBUTIONS = ("loguniform", "uniform", "hdr")
PROTOCOLS = ("static", "dynamic")
LEVELS = 256

INVEMOR = DATA / "crf" / "emor" / "invemor.txt"


def _invemor_kwargs() -> dict:
    from torchhdr.io import read_invemor

    return {"basis": read_invemor(INVEMOR)}


# torchhdr methods: (row name, function in torchhdr.calibration, fallback submodules to look in, keyword arguments:
# a dict, or a function returning one, called once at setup, e.g. to read a basis file).
# Every function maps (images (B, N, C, H, W), exposure (B, N)) -> linear inverse response (B, C, 256).
TORCH_METHODS = (
    ("torchhdr debevec", "calibrate_debevec", ("debevec",), {}),
    ("torchhdr debevec s300 l30", "calibrate_debevec", ("debevec",), {"samples": 300, "smoothness": 30.0}),
    ("torchhdr robertson", "calibrate_robertson", ("robertson",), {}),
    ("torchhdr mitsunaga_nayar", "calibrate_mitsunaga_nayar", ("mitsunaga_nayar",), {}),
    ("torchhdr grossberg_nayar", "calibrate_grossberg_nayar", ("grossberg_nayar", "grossberg"), _invemor_kwargs),
    ("torchhdr lee", "calibrate_lee", ("rank", "lee"), {}),
    ("torchhdr badki", "calibrate_badki", ("badki",), {}),
)
# the baselines the dynamic Badki target is compared with (each median must be >= 2x Badki's)
BADKI_BASELINES = ("torchhdr debevec", "torchhdr robertson", "opencv debevec", "opencv robertson gaps filled")


# ----------------------------------------------------------------------------------------------------------------
# data


def load_curves(indices: list[int]):
    from torchhdr.testing import response_dorf

    return [response_dorf(str(DORF), i) for i in indices]


def hdr_luminance() -> torch.Tensor:
    """Flattened luminance of the real HDR image, normalised by its 99th percentile (finite, > 0 pixels only)."""
    from torchhdr.io import read_exr

    img = read_exr(HDR_IMAGE).double()
    if img.shape[0] >= 3:
        lum = 0.2126 * img[0] + 0.7152 * img[1] + 0.0722 * img[2]
    else:
        lum = img[0]
    lum = lum.flatten()
    lum = lum[torch.isfinite(lum) & (lum > 0)]
    return lum / torch.quantile(lum[:: max(1, lum.numel() // 1_000_000)], 0.99)


def irradiance(dist: str, batch: int, size: int, g: torch.Generator, hdr: torch.Tensor | None) -> torch.Tensor:
    """``(B, 1, 1, H, W)`` float64 irradiance samples from the named distribution."""
    shape = (batch, 1, 1, size, size)
    if dist == "loguniform":
        return torch.exp2(-7.0 + 8.0 * torch.rand(shape, generator=g, dtype=torch.float64))
    if dist == "uniform":
        return torch.rand(shape, generator=g, dtype=torch.float64)
    if dist == "hdr":
        idx = torch.randint(0, hdr.numel(), shape, generator=g)
        return hdr[idx]
    raise ValueError(f"distribution: expected one of {DISTRIBUTIONS}, got {dist!r}")


def add_noise_quantise(z: torch.Tensor, noise: float, g: torch.Generator) -> torch.Tensor:
    """Gaussian noise of std ``noise`` on response values ``z`` (float64), 8-bit rounding, clip; -> float32."""
    if noise > 0:
        z = z + noise * torch.randn(z.shape, generator=g, dtype=torch.float64)
    return ((z * 255.0).round().clamp(0.0, 255.0) / 255.0).float()


def make_stacks(curves, E: torch.Tensor, noise: float, g: torch.Generator) -> torch.Tensor:
    """Static protocol: ``(B, N, 1, H, W)`` float32 8-bit-quantised stacks; curve b applied to stack b."""
    t = torch.tensor(EXPOSURES, dtype=torch.float64).view(1, -1, 1, 1, 1)
    x = (E * t).clamp(0.0, 1.0)
    z = torch.stack([curves[b](x[b]) for b in range(len(curves))])
    return add_noise_quantise(z, noise, g)


def align_crop(frames: torch.Tensor, shifts: torch.Tensor, shake: int) -> torch.Tensor:
    """Remove known integer camera shifts: crop every frame to a common window of the reference view.

    ``frames (N, C, H, W), shifts (N, 2) (dx, dy) -> (N, C, H - 2 shake, W - 2 shake)``. With the
    ``synthetic_stack`` convention ``frame_n(x, y) = reference(x + dx_n, y + dy_n)``, output pixel ``(x, y)`` of every
    frame shows reference pixel ``(x + x0, y + y0)``, ``x0 = max_n dx_n``, ``y0 = max_n dy_n`` (``|shift| <= shake``
    and the reference's zero shift keep the window inside every frame).
    """
    n, _, h, w = frames.shape
    hh, ww = h - 2 * shake, w - 2 * shake
    x0, y0 = int(shifts[:, 0].max()), int(shifts[:, 1].max())
    out = []
    for i in range(n):
        ys, xs = y0 - int(shifts[i, 1]), x0 - int(shifts[i, 0])
        out.append(frames[i, :, ys:ys + hh, xs:xs + ww])
    return torch.stack(out)


def make_dynamic_scenes(curves, indices, height: int, width: int, shake: int, objects: int, object_scale: float,
                        seed: int):
    """Dynamic protocol, before noise: aligned noise-free response values and motion masks.

    Returns ``z (B, N, 1, h, w)`` float64 (unquantised ``f(clip(X))``), ``static (B, N, 1, h, w)`` bool (True where no
    moving object covers the pixel in that frame or the reference), both after :func:`align_crop`.
    """
    from torchhdr.testing import synthetic_stack

    zs, masks = [], []
    for curve, idx in zip(curves, indices):
        g = torch.Generator().manual_seed(seed * 1_000_003 + 7919 * idx + 17)
        n = len(EXPOSURES)
        shifts = torch.randint(-shake, shake + 1, (1, n, 2), generator=g)
        shifts[:, n // 2] = 0
        s = synthetic_stack(height=height, width=width, channels=1, exposures=list(EXPOSURES), response=curve,
                            noise=None, bits=None, shifts=shifts, moving_objects=objects, object_scale=object_scale,
                            reference=n // 2, generator=g, dtype=torch.float64)
        zs.append(align_crop(s.images[0], s.shifts[0], shake))
        masks.append(align_crop(s.masks[0], s.shifts[0], shake))
    return torch.stack(zs), torch.stack(masks)


def coverage(static: torch.Tensor) -> dict:
    """Fraction of pixels covered by moving objects, from ``(B, N, 1, h, w)`` static masks."""
    moving = ~static
    per_stack = moving.double().mean(dim=(1, 2, 3, 4))  # per frame, averaged over the frames
    union = moving.any(dim=1).double().mean(dim=(1, 2, 3))  # in some frame
    return {"mean_per_frame": float(per_stack.mean()), "min_per_frame": float(per_stack.min()),
            "mean_union": float(union.mean()), "min_union": float(union.min())}


# ----------------------------------------------------------------------------------------------------------------
# methods: each maps (images (B,N,1,H,W) float32, exposure (B,N) float32) -> (B, 1, L) linear inverse response


def _find(func_name: str, modules: tuple[str, ...]):
    """``torchhdr.calibration.<func_name>``, else from one of its submodules; raises ImportError when absent."""
    errors = []
    try:
        return getattr(importlib.import_module("torchhdr.calibration"), func_name)
    except (ImportError, AttributeError) as e:
        errors.append(f"{type(e).__name__}: {e}")
    for mod in modules:
        try:
            return getattr(importlib.import_module(f"torchhdr.calibration.{mod}"), func_name)
        except (ImportError, AttributeError) as e:
            errors.append(f"{type(e).__name__}: {e}")
    raise ImportError(f"{func_name} not found ({'; '.join(errors)})")


def torch_methods() -> dict:
    out = {}
    for name, func_name, modules, kwargs in TORCH_METHODS:
        try:
            fn = _find(func_name, modules)
        except ImportError as e:
            print(f"note: skipping {name} ({str(e)[:200]})")
            continue
        if callable(kwargs):
            try:
                kwargs = kwargs()
            except Exception as e:  # noqa: BLE001 - e.g. a missing basis file: skip the method, like a missing import
                print(f"note: skipping {name} (its arguments could not be built: {type(e).__name__}: {e})")
                continue
        out[name] = functools.partial(fn, **kwargs)
    return out


def opencv_methods() -> dict:
    try:
        import cv2
    except ImportError as e:
        print(f"note: skipping OpenCV baselines ({e})")
        return {}

    def run(factory, fill_gaps=False):
        def f(im: torch.Tensor, ex: torch.Tensor) -> torch.Tensor:
            z8 = (im[:, :, 0] * 255.0).round().to(torch.uint8).numpy()  # (B, N, H, W)
            res = []
            for b in range(z8.shape[0]):
                frames = [np.ascontiguousarray(np.repeat(z8[b, n][..., None], 3, axis=2)) for n in range(z8.shape[1])]
                times = ex[b].numpy().astype(np.float32)
                r = factory().process(frames, times)  # (256, 1, 3) float32, linear
                g = np.asarray(r, dtype=np.float64).reshape(-1, 3)[:, 1].copy()
                ok = np.isfinite(g)
                if fill_gaps and 2 <= ok.sum() < g.size:  # levels never observed come back NaN: interpolate them
                    lev = np.arange(g.size)
                    g[~ok] = np.interp(lev[~ok], lev[ok], g[ok])
                res.append(torch.from_numpy(g))
            return torch.stack(res).unsqueeze(1)

        return f

    return {
        "opencv debevec": run(cv2.createCalibrateDebevec),
        "opencv robertson": run(cv2.createCalibrateRobertson),
        "opencv robertson gaps filled": run(cv2.createCalibrateRobertson, fill_gaps=True),
    }


# ----------------------------------------------------------------------------------------------------------------
# evaluation


def quantile(values: np.ndarray, q: float) -> float:
    return float(np.quantile(values, q, method="higher")) if values.size else float("nan")


def run_method(method, images: torch.Tensor, exposure: torch.Tensor):
    """Run a method on the batch; if the batched call raises, rerun stack by stack so one bad stack fails alone.

    Returns ``(estimate (B, 1, L) float64 with NaN rows for failed stacks | None, first error | None, #failed)``.
    """
    try:
        with torch.inference_mode():
            return method(images, exposure).double(), None, 0
    except Exception as e:  # noqa: BLE001 - a method failing is a result, not a crash of the evaluation
        first = f"{type(e).__name__}: {e}"
    rows, failed = [], 0
    for b in range(images.shape[0]):
        try:
            with torch.inference_mode():
                rows.append(method(images[b:b + 1], exposure[b:b + 1]).double())
        except Exception:  # noqa: BLE001
            rows.append(None)
            failed += 1
    if failed == len(rows):
        return None, first[:300], failed
    like = next(r for r in rows if r is not None)
    est = torch.cat([torch.full_like(like, float("nan")) if r is None else r for r in rows])
    return est, first[:300], failed


def score(name: str, method, images: torch.Tensor, exposure: torch.Tensor, truth: torch.Tensor, meta: dict):
    """Run one method on one batch of stacks: the table row and the per-stack RMSE (inf where it failed)."""
    from torchhdr.metrics import inverse_crf_rmse

    B = images.shape[0]
    t0 = time.perf_counter()
    est, error, failed = run_method(method, images, exposure)
    secs = time.perf_counter() - t0
    rmse = np.full(B, np.inf)
    if est is None:
        nonmono = np.ones(B, dtype=bool)
        nonfinite = np.ones(B, dtype=bool)
    else:
        finite = torch.isfinite(est).flatten(1).all(1)
        nonfinite = (~finite).numpy()
        nonmono = (est.diff(dim=-1) < 0).flatten(1).any(1).numpy() | nonfinite
        if bool(finite.any()):
            rmse[finite.numpy()] = inverse_crf_rmse(est[finite], truth[finite]).numpy()
    row = {
        "method": name, **meta, "curves": B,
        "median": quantile(rmse, 0.5), "p90": quantile(rmse, 0.9),
        "non_monotone": float(nonmono.mean()), "non_finite": float(nonfinite.mean()),
        "seconds": secs, "error": error, "failed_stacks": failed,
    }
    return row, rmse, nonmono, nonfinite


def _log(row: dict) -> None:
    print(f"  {row['protocol']:7s} {row['distribution']:10s} noise {row['noise']:<7g} {row['method']:28s} "
          f"median {row['median']:.4f}  {row['seconds']:6.1f} s" + (f"  ERROR {row['error']}" if row["error"] else ""),
          file=sys.stderr, flush=True)


def evaluate_static(methods: dict, curves, truth: torch.Tensor, dists, noises, size: int, seed: int):
    hdr = hdr_luminance() if "hdr" in dists else None
    B = len(curves)
    exposure = torch.tensor(EXPOSURES, dtype=torch.float32).expand(B, -1).contiguous()
    rows, per_stack = [], {}
    for di, dist in enumerate(dists):
        for ni, noise in enumerate(noises):
            g = torch.Generator().manual_seed(seed * 1000 + di * 10 + ni)
            E = irradiance(dist, B, size, g, hdr)
            images = make_stacks(curves, E, noise, g)
            for name, method in methods.items():
                row, *res = score(name, method, images, exposure, truth,
                                  {"protocol": "static", "distribution": dist, "noise": noise})
                rows.append(row)
                per_stack[("static", name, dist, noise)] = res
                _log(row)
    return rows, per_stack


def evaluate_dynamic(methods: dict, curves, indices, truth: torch.Tensor, noises, height: int, width: int,
                     shake: int, objects: int, object_scale: float, seed: int):
    B = len(curves)
    exposure = torch.tensor(EXPOSURES, dtype=torch.float32).expand(B, -1).contiguous()
    t0 = time.perf_counter()
    clean, static = make_dynamic_scenes(curves, indices, height, width, shake, objects, object_scale, seed)
    info = {"height": height, "width": width, "aligned": list(clean.shape[-2:]), "shake": shake, "objects": objects,
            "object_scale": object_scale, "covered_fraction": coverage(static),
            "render_seconds": time.perf_counter() - t0}
    cov = info["covered_fraction"]
    print(f"dynamic protocol: moving objects cover {cov['mean_per_frame']:.1%} of the pixels per frame on average "
          f"(min {cov['min_per_frame']:.1%} over stacks), {cov['mean_union']:.1%} in some frame "
          f"(min {cov['min_union']:.1%})", flush=True)
    rows, per_stack = [], {}
    for ni, noise in enumerate(noises):
        g = torch.Generator().manual_seed(seed * 1000 + 500 + ni)
        images = add_noise_quantise(clean, noise, g)
        for name, method in methods.items():
            row, *res = score(name, method, images, exposure, truth,
                              {"protocol": "dynamic", "distribution": "procedural", "noise": noise})
            rows.append(row)
            per_stack[("dynamic", name, "procedural", noise)] = res
            _log(row)
    return rows, per_stack, info


def summarise(per_stack: dict, methods, protocols) -> list[dict]:
    """Pooled rows per protocol x method (all noise levels and distributions)."""
    out = []
    for proto in protocols:
        for name in methods:
            parts = [v for k, v in per_stack.items() if k[0] == proto and k[1] == name]
            if not parts:
                continue
            rmse = np.concatenate([p[0] for p in parts])
            out.append({"protocol": proto, "method": name, "stacks": int(rmse.size),
                        "median": quantile(rmse, 0.5), "p90": quantile(rmse, 0.9),
                        "non_monotone": float(np.concatenate([p[1] for p in parts]).mean()),
                        "non_finite": float(np.concatenate([p[2] for p in parts]).mean())})
    return out


def check_targets(rows: list[dict], methods, protocols) -> list[dict]:
    """The issue-3 targets, one entry each: status pass / fail / skipped and the numbers behind it."""
    def med(proto, name, noise=None):
        return {(r["distribution"], r["noise"]): r["median"] for r in rows
                if r["protocol"] == proto and r["method"] == name and (noise is None or r["noise"] == noise)}

    out = []
    for name in ("torchhdr badki", "torchhdr lee"):
        target = f"static {name} median <= 0.01 at every noise level and distribution"
        if "static" not in protocols or name not in methods:
            out.append({"target": target, "status": "skipped",
                        "detail": "static protocol not run" if "static" not in protocols else "method not available"})
            continue
        m = med("static", name)
        worst = max(m, key=m.get)
        out.append({"target": target, "status": "pass" if all(v <= 0.01 for v in m.values()) else "fail",
                    "detail": f"worst median {m[worst]:.4f} at {worst[0]} noise {worst[1]:g}"})
    name = "torchhdr badki"
    targets = ("dynamic torchhdr badki median <= 0.02 at every noise level",
               "dynamic torchhdr badki median <= 0.5 x the medians of " + ", ".join(BADKI_BASELINES)
               + " at every noise level")
    if "dynamic" not in protocols or name not in methods:
        why = "dynamic protocol not run" if "dynamic" not in protocols else "method not available"
        return out + [{"target": t, "status": "skipped", "detail": why} for t in targets]
    m = med("dynamic", name)
    worst = max(m, key=m.get)
    out.append({"target": targets[0], "status": "pass" if all(v <= 0.02 for v in m.values()) else "fail",
                "detail": f"worst median {m[worst]:.4f} at noise {worst[1]:g}"})
    ratios, missing = {}, [b for b in BADKI_BASELINES if b not in methods]
    for base in BADKI_BASELINES:
        if base in methods:
            mb = med("dynamic", base)
            for k, v in m.items():
                ratios[(base, k[1])] = v / mb[k] if mb[k] > 0 else math.inf
    if ratios:
        wk = max(ratios, key=ratios.get)
        ok = all(r <= 0.5 for r in ratios.values())
        detail = f"worst ratio {ratios[wk]:.3f} vs {wk[0]} at noise {wk[1]:g}"
    else:
        ok, detail = False, "no baseline available"
    if missing:
        detail += f" (baselines missing: {', '.join(missing)})"
    out.append({"target": targets[1], "status": "pass" if ok else "fail", "detail": detail})
    return out


def print_table(rows) -> None:
    head = f"{'protocol':8s} {'distribution':12s} {'noise':>7s} {'method':28s} {'median':>8s} {'p90':>8s} " \
           f"{'non-mono':>9s} {'non-fin':>8s} {'raised':>6s} {'time s':>7s}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['protocol']:8s} {r['distribution']:12s} {r['noise']:7.4f} {r['method']:28s} {r['median']:8.4f} "
              f"{r['p90']:8.4f} {r['non_monotone']:9.3f} {r['non_finite']:8.3f} {r['failed_stacks']:6d} "
              f"{r['seconds']:7.1f}")


def print_summary(summary) -> None:
    head = f"{'protocol':8s} {'method':28s} {'stacks':>6s} {'median':>8s} {'p90':>8s} {'non-mono':>9s} {'non-fin':>8s}"
    print(head)
    print("-" * len(head))
    for r in summary:
        print(f"{r['protocol']:8s} {r['method']:28s} {r['stacks']:6d} {r['median']:8.4f} {r['p90']:8.4f} "
              f"{r['non_monotone']:9.3f} {r['non_finite']:8.3f}")


def _finite_or_none(v):
    return v if isinstance(v, float) and math.isfinite(v) else (None if isinstance(v, float) else v)


XMAX = {"static": 0.1, "dynamic": 0.2}


def plot_cumulative(path: pathlib.Path, per_stack: dict, methods, protocols) -> None:
    """Cumulative RMSE curves (fraction of stacks with RMSE <= x, all noise levels and distributions pooled), one
    panel per protocol (as seed 001 Fig. 1 / 2); PIL only."""
    from PIL import Image, ImageDraw

    pw, ph, m = 480, 360, 44
    legend_h = 18 * len(methods) + 10
    img = Image.new("RGB", (max(pw * len(protocols), 520), ph + legend_h), "white")
    d = ImageDraw.Draw(img)
    palette = ["red", "blue", "green", "orange", "purple", "brown", "black", "magenta", "teal", "olive", "navy",
               "gray"]
    colours = {name: palette[i % len(palette)] for i, name in enumerate(methods)}
    for pi, proto in enumerate(protocols):
        xmax = XMAX.get(proto, 0.1)
        xs = np.linspace(0.0, xmax, 301)
        ox = pi * pw
        x0, y0, x1, y1 = ox + m, 22, ox + pw - 12, ph - m + 10
        d.rectangle([x0, y0, x1, y1], outline="black")
        n_stacks = 0
        for name in methods:
            parts = [v[0] for k, v in per_stack.items() if k[0] == proto and k[1] == name]
            if not parts:
                continue
            r = np.concatenate(parts)
            n_stacks = r.size
            frac = (r[None, :] <= xs[:, None]).mean(1)
            px = x0 + xs / xmax * (x1 - x0)
            py = y1 - frac * (y1 - y0)
            d.line(list(zip(px.tolist(), py.tolist())), fill=colours[name], width=2)
        d.text((x0, 5), f"{proto} protocol ({n_stacks} stacks, all noise levels)", fill="black")
        for t in range(6):
            x = x0 + t / 5 * (x1 - x0)
            d.line([x, y1, x, y1 + 4], fill="black")
            d.text((x - 12, y1 + 6), f"{t / 5 * xmax:.2f}", fill="black")
        for t in range(5):
            y = y1 - t / 4 * (y1 - y0)
            d.line([x0 - 4, y, x0, y], fill="black")
            d.text((ox + 8, y - 6), f"{t / 4:.2f}", fill="black")
    ly = ph + 4
    for i, name in enumerate(methods):
        d.line([10, ly + 18 * i + 7, 40, ly + 18 * i + 7], fill=colours[name], width=3)
        d.text((46, ly + 18 * i), name, fill="black")
    d.text((260, ly), "x: inverse-CRF RMSE, y: fraction of stacks <= x", fill="black")
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path, format="PNG")


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW, e.g. 96x128, got {text!r}") from None
    return h, w


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--protocol", choices=("static", "dynamic", "both"), default="both")
    p.add_argument("--curves", type=int, default=None,
                   help="number of DoRF curves, evenly spread over 0..200 (default 201, quick 6)")
    p.add_argument("--quick", action="store_true",
                   help="6 curves, noise {0, 0.01}; static: loguniform only, 32x32; dynamic: 48x64, shake 4")
    p.add_argument("--size", type=int, default=None, help="static stack side H = W (default 64, quick 32)")
    p.add_argument("--dynamic-size", type=_size, default=None, help="dynamic frame size HxW (default 96x128, "
                   "quick 48x64), before the alignment crop")
    p.add_argument("--shake", type=int, default=None, help="max camera shift per frame in px (default 8, quick 4)")
    p.add_argument("--objects", type=int, default=3, help="moving objects per dynamic stack")
    p.add_argument("--object-scale", type=float, default=1.75, help="size factor of the moving objects")
    p.add_argument("--methods", default=None, help="comma-separated substrings: evaluate only the methods whose row "
                   "name contains one of them (e.g. 'badki,debevec,opencv robertson')")
    p.add_argument("--json", type=pathlib.Path, default=None)
    p.add_argument("--plot", type=pathlib.Path, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    args = p.parse_args(argv)

    if not DORF.exists():
        print(f"error: DoRF curves not found at {DORF}", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    n_curves = args.curves if args.curves is not None else (6 if args.quick else 201)
    if not 1 <= n_curves <= 201:
        p.error(f"--curves: expected 1..201, got {n_curves}")
    protocols = PROTOCOLS if args.protocol == "both" else (args.protocol,)
    size = args.size or (32 if args.quick else 64)
    dyn_h, dyn_w = args.dynamic_size or ((48, 64) if args.quick else (96, 128))
    shake = args.shake if args.shake is not None else (4 if args.quick else 8)
    if shake < 0 or min(dyn_h, dyn_w) - 2 * shake < 8:
        p.error(f"--shake: expected 0 <= shake and frames at least 8 px after cropping 2 x shake, got {shake} "
                f"for {dyn_h}x{dyn_w}")
    if args.objects < 0 or not args.object_scale > 0:
        p.error("--objects: expected >= 0 and --object-scale > 0")
    noises = (0.0, 0.01) if args.quick else NOISES
    dists = ("loguniform",) if args.quick else DISTRIBUTIONS
    if "hdr" in dists and not HDR_IMAGE.exists():
        print(f"note: skipping the hdr distribution ({HDR_IMAGE} missing)")
        dists = tuple(d for d in dists if d != "hdr")

    indices = np.unique(np.linspace(0, 200, n_curves).round().astype(int)).tolist()
    curves = load_curves(indices)
    truth = torch.stack([c.inverse_lut(LEVELS, dtype=torch.float64) for c in curves]).unsqueeze(1)  # (B, 1, L)
    methods = {**torch_methods(), **opencv_methods()}
    if args.methods:
        wanted = [w.strip() for w in args.methods.split(",") if w.strip()]
        methods = {k: v for k, v in methods.items() if any(w in k for w in wanted)}
        if not methods:
            p.error(f"--methods: no available method matches {wanted}")
    rows, per_stack, seconds, dyn_info = [], {}, {}, None
    t_all = time.perf_counter()
    if "static" in protocols:
        t0 = time.perf_counter()
        r, ps = evaluate_static(methods, curves, truth, dists, noises, size, args.seed)
        rows, per_stack = rows + r, {**per_stack, **ps}
        seconds["static"] = time.perf_counter() - t0
    if "dynamic" in protocols:
        t0 = time.perf_counter()
        r, ps, dyn_info = evaluate_dynamic(methods, curves, indices, truth, noises, dyn_h, dyn_w, shake, args.objects,
                                           args.object_scale, args.seed)
        rows, per_stack = rows + r, {**per_stack, **ps}
        seconds["dynamic"] = time.perf_counter() - t0
    total = time.perf_counter() - t_all

    print(f"{len(indices)} DoRF curves, exposures {list(EXPOSURES)}, noise {list(noises)}, "
          f"torch threads {torch.get_num_threads()}, total {total:.1f} s")
    if "static" in protocols:
        print(f"static protocol: {size}x{size} samples, distributions {list(dists)}, {seconds['static']:.1f} s")
    if dyn_info is not None:
        cov = dyn_info["covered_fraction"]
        print(f"dynamic protocol: {dyn_h}x{dyn_w} frames, shake <= {shake} px removed by cropping to "
              f"{dyn_info['aligned'][0]}x{dyn_info['aligned'][1]}, {args.objects} moving objects (scale "
              f"{args.object_scale:g}) covering {cov['mean_per_frame']:.1%} of the pixels per frame (min "
              f"{cov['min_per_frame']:.1%}), {cov['mean_union']:.1%} in some frame, {seconds['dynamic']:.1f} s")
    print_table(rows)
    print()
    summary = summarise(per_stack, list(methods), protocols)
    print_summary(summary)
    print()
    targets = check_targets(rows, methods, protocols)
    for t in targets:
        print(f"target {t['status'].upper():7s} {t['target']}: {t['detail']}")
    if args.json:
        payload = {
            "protocol": "seed 001 section 4.1", "protocols": list(protocols), "curves": indices,
            "exposures": list(EXPOSURES), "noises": list(noises), "seed": args.seed, "torch": torch.__version__,
            "threads": torch.get_num_threads(), "total_seconds": total, "methods": list(methods),
            "rows": [{k: _finite_or_none(v) for k, v in r.items()} for r in rows],
            "summary": [{k: _finite_or_none(v) for k, v in r.items()} for r in summary],
            "targets": targets,
        }
        if "static" in protocols:
            payload["static"] = {"size": size, "distributions": list(dists), "seconds": seconds["static"]}
        if dyn_info is not None:
            payload["dynamic"] = {**dyn_info, "seconds": seconds["dynamic"]}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=1))
    if args.plot:
        plot_cumulative(args.plot, per_stack, list(methods), protocols)
    return 0


if __name__ == "__main__":
    sys.exit(main())
