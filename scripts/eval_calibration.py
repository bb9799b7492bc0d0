#!/usr/bin/env python
"""Accuracy of camera-response calibration on synthetic static stacks (seed 001, section 4.1, static protocol).

Usage::

    python scripts/eval_calibration.py [--curves N] [--quick] [--json out.json] [--plot cum.png]
                                       [--size 64] [--seed 0] [--threads 2]

Protocol (after Badki et al., ICCP 2015, seed 001 section 4.1, *static* part only):

* Irradiance samples ``E`` per stack (``H x W`` samples, laid out as an image; calibration only needs grid sampling,
  not spatial structure) from three distributions: ``loguniform`` (``log2 E`` uniform in [-7, 1]), ``uniform``
  (``E`` uniform in [0, 1]) and ``hdr`` (luminance of the real HDR image ``exr/ScanLines/Desk.exr``, normalised by
  its 99th percentile, pixels drawn at random per stack).
* Five exposures a stop apart: ``t = 0.0625, 0.125, 0.25, 0.5, 1``. Pixel value ``Z = clip(q8(f(clip(E t)) + n))``
  with ``f`` one of the 201 DoRF curves (``crf/dorf/dorf_201_curves.npz``, ``I`` = irradiance grid, ``B`` =
  responses), ``n`` Gaussian noise of std in {0, 0.0025, 0.005, 0.0075, 0.01} added after the response, ``q8``
  8-bit rounding, clip to [0, 1]. Stacks are ``(B, N=5, C=1, H, W)``, batched over the curves.
* Methods: torchhdr ``calibrate_debevec`` (defaults, and ``samples=300, smoothness=30``), ``calibrate_robertson``,
  ``calibrate_mitsunaga_nayar``; OpenCV ``createCalibrateDebevec`` / ``createCalibrateRobertson`` (defaults) on the
  same stacks (uint8 BGR replicate of the grey frames, one channel of the result). A method that cannot be imported
  is skipped with a printed note. OpenCV's Robertson returns NaN at pixel levels that never occur in the stack
  (0/0 in its level average), which makes it fail on most small stacks; it is reported as is, plus a row
  "opencv robertson gaps filled" where those levels are linearly interpolated from the observed ones (ends held).
* Metric: ``torchhdr.metrics.inverse_crf_rmse`` against the true inverse response (``.inverse_lut(256)``).
  Reported per method x noise x distribution: median and 90th-percentile RMSE over the curves, the fraction of
  non-monotone estimates (any decreasing step) and the fraction of non-finite estimates (counted as RMSE = inf;
  quantiles use the "higher" rule so a failure is never interpolated away). A method that raises on the batch is
  rerun stack by stack; stacks that still raise count as non-finite, and the row records the first error and the
  number of failed stacks (torchhdr Robertson rejects stacks without the mid level 128, e.g. some ``hdr`` ones).

Not in scope (yet): the *dynamic* protocol of section 4.1 (camera shake, moving objects).

``--quick`` (for the test): 6 curves, noise {0, 0.01}, the ``loguniform`` distribution, 32 x 32.
"""

from __future__ import annotations

import argparse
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
LEVELS = 256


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


def make_stacks(curves, E: torch.Tensor, noise: float, g: torch.Generator) -> torch.Tensor:
    """``(B, N, 1, H, W)`` float32 8-bit-quantised stacks; curve b applied to stack b."""
    t = torch.tensor(EXPOSURES, dtype=torch.float64).view(1, -1, 1, 1, 1)
    x = (E * t).clamp(0.0, 1.0)
    z = torch.stack([curves[b](x[b]) for b in range(len(curves))])
    if noise > 0:
        z = z + noise * torch.randn(z.shape, generator=g, dtype=torch.float64)
    z = (z * 255.0).round().clamp(0.0, 255.0) / 255.0
    return z.float()


# ----------------------------------------------------------------------------------------------------------------
# methods: each maps (images (B,N,1,H,W) float32, exposure (B,N) float32) -> (B, 1, L) linear inverse response


def torch_methods() -> dict:
    out = {}
    try:
        from torchhdr.calibration import calibrate_debevec

        out["torchhdr debevec"] = lambda im, ex: calibrate_debevec(im, ex)
        out["torchhdr debevec s300 l30"] = lambda im, ex: calibrate_debevec(im, ex, samples=300, smoothness=30.0)
    except ImportError as e:  # pragma: no cover - depends on the tree
        print(f"note: skipping torchhdr calibrate_debevec ({e})")
    try:
        from torchhdr.calibration import calibrate_robertson

        out["torchhdr robertson"] = lambda im, ex: calibrate_robertson(im, ex)
    except ImportError as e:  # pragma: no cover
        print(f"note: skipping torchhdr calibrate_robertson ({e})")
    try:
        from torchhdr.calibration import calibrate_mitsunaga_nayar

        out["torchhdr mitsunaga_nayar"] = lambda im, ex: calibrate_mitsunaga_nayar(im, ex)
    except ImportError as e:  # pragma: no cover
        print(f"note: skipping torchhdr calibrate_mitsunaga_nayar ({e})")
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
        return None, first, failed
    like = next(r for r in rows if r is not None)
    est = torch.cat([torch.full_like(like, float("nan")) if r is None else r for r in rows])
    return est, first[:300], failed


def evaluate(methods: dict, curves, truth: torch.Tensor, dists, noises, size: int, seed: int, verbose: bool = True):
    from torchhdr.metrics import inverse_crf_rmse

    hdr = hdr_luminance() if "hdr" in dists else None
    B = len(curves)
    exposure = torch.tensor(EXPOSURES, dtype=torch.float32).expand(B, -1).contiguous()
    rows, rmse_all = [], {}
    for di, dist in enumerate(dists):
        for ni, noise in enumerate(noises):
            g = torch.Generator().manual_seed(seed * 1000 + di * 10 + ni)
            E = irradiance(dist, B, size, g, hdr)
            images = make_stacks(curves, E, noise, g)
            for name, method in methods.items():
                t0 = time.perf_counter()
                est, error, failed = run_method(method, images, exposure)
                secs = time.perf_counter() - t0
                if est is None:
                    rmse = np.full(B, np.inf)
                    nonmono = np.ones(B, dtype=bool)
                    nonfinite = np.ones(B, dtype=bool)
                else:
                    finite = torch.isfinite(est).flatten(1).all(1)
                    nonfinite = (~finite).numpy()
                    nonmono = (est.diff(dim=-1) < 0).flatten(1).any(1).numpy() | nonfinite
                    rmse = np.full(B, np.inf)
                    if bool(finite.any()):
                        ok = finite.numpy()
                        rmse[ok] = inverse_crf_rmse(est[finite], truth[finite]).numpy()
                row = {
                    "method": name, "distribution": dist, "noise": noise, "curves": B,
                    "median": quantile(rmse, 0.5), "p90": quantile(rmse, 0.9),
                    "non_monotone": float(nonmono.mean()), "non_finite": float(nonfinite.mean()),
                    "seconds": secs, "error": error, "failed_stacks": failed,
                }
                rows.append(row)
                rmse_all[(name, dist, noise)] = rmse
                if verbose:
                    print(f"  {dist:10s} noise {noise:<7g} {name:28s} median {row['median']:.4f}  "
                          f"{secs:6.1f} s" + (f"  ERROR {error}" if error else ""), file=sys.stderr, flush=True)
    return rows, rmse_all


def print_table(rows) -> None:
    head = f"{'distribution':12s} {'noise':>7s} {'method':28s} {'median':>8s} {'p90':>8s} {'non-mono':>9s} " \
           f"{'non-fin':>8s} {'raised':>6s} {'time s':>7s}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['distribution']:12s} {r['noise']:7.4f} {r['method']:28s} {r['median']:8.4f} {r['p90']:8.4f} "
              f"{r['non_monotone']:9.3f} {r['non_finite']:8.3f} {r['failed_stacks']:6d} {r['seconds']:7.1f}")


def _finite_or_none(v):
    return v if isinstance(v, float) and math.isfinite(v) else (None if isinstance(v, float) else v)


def plot_cumulative(path: pathlib.Path, rmse_all: dict, methods, dists, noises, xmax: float = 0.1) -> None:
    """Cumulative RMSE curves (fraction of curves with RMSE <= x), one panel per distribution x noise (PIL)."""
    from PIL import Image, ImageDraw

    pw, ph, m = 320, 240, 40
    legend_h = 18 * len(methods) + 10
    img = Image.new("RGB", (pw * len(noises), ph * len(dists) + legend_h), "white")
    d = ImageDraw.Draw(img)
    palette = ["red", "blue", "green", "orange", "purple", "brown", "black", "magenta", "teal"]
    colours = {name: palette[i % len(palette)] for i, name in enumerate(methods)}
    xs = np.linspace(0.0, xmax, 201)
    for di, dist in enumerate(dists):
        for ni, noise in enumerate(noises):
            ox, oy = ni * pw, di * ph
            x0, y0, x1, y1 = ox + m, oy + 20, ox + pw - 10, oy + ph - m + 10
            d.rectangle([x0, y0, x1, y1], outline="black")
            d.text((x0, oy + 4), f"{dist}, noise {noise:g}", fill="black")
            for t in range(6):
                x = x0 + t / 5 * (x1 - x0)
                d.line([x, y1, x, y1 + 4], fill="black")
                d.text((x - 10, y1 + 6), f"{t / 5 * xmax:.2f}", fill="black")
            for t in range(3):
                y = y1 - t / 2 * (y1 - y0)
                d.line([x0 - 4, y, x0, y], fill="black")
                d.text((ox + 6, y - 6), f"{t / 2:.1f}", fill="black")
            for name in methods:
                r = rmse_all.get((name, dist, noise))
                if r is None:
                    continue
                frac = (r[None, :] <= xs[:, None]).mean(1)
                px = x0 + xs / xmax * (x1 - x0)
                py = y1 - frac * (y1 - y0)
                d.line(list(zip(px.tolist(), py.tolist())), fill=colours[name], width=2)
    ly = ph * len(dists) + 4
    for i, name in enumerate(methods):
        d.line([10, ly + 18 * i + 7, 40, ly + 18 * i + 7], fill=colours[name], width=3)
        d.text((46, ly + 18 * i), name, fill="black")
    d.text((pw * len(noises) - 300, ly), "x: inverse-CRF RMSE, y: fraction of curves <= x", fill="black")
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path, format="PNG")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--curves", type=int, default=201, help="number of DoRF curves (evenly spread over 0..200)")
    p.add_argument("--quick", action="store_true", help="6 curves, noise {0, 0.01}, loguniform only, 32x32")
    p.add_argument("--size", type=int, default=None, help="stack side H = W (default 64, quick 32)")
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
    n_curves = 6 if args.quick else args.curves
    if not 1 <= n_curves <= 201:
        p.error(f"--curves: expected 1..201, got {n_curves}")
    size = args.size or (32 if args.quick else 64)
    noises = (0.0, 0.01) if args.quick else NOISES
    dists = ("loguniform",) if args.quick else DISTRIBUTIONS
    if "hdr" in dists and not HDR_IMAGE.exists():
        print(f"note: skipping the hdr distribution ({HDR_IMAGE} missing)")
        dists = tuple(d for d in dists if d != "hdr")

    indices = np.unique(np.linspace(0, 200, n_curves).round().astype(int)).tolist()
    curves = load_curves(indices)
    truth = torch.stack([c.inverse_lut(LEVELS, dtype=torch.float64) for c in curves]).unsqueeze(1)  # (B, 1, L)
    methods = {**torch_methods(), **opencv_methods()}
    t0 = time.perf_counter()
    rows, rmse_all = evaluate(methods, curves, truth, dists, noises, size, args.seed)
    total = time.perf_counter() - t0
    print(f"static protocol: {len(indices)} DoRF curves, {size}x{size} samples, exposures {list(EXPOSURES)}, "
          f"torch threads {torch.get_num_threads()}, total {total:.1f} s")
    print_table(rows)
    if args.json:
        payload = {
            "protocol": "seed 001 section 4.1, static", "curves": indices, "size": size,
            "exposures": list(EXPOSURES), "noises": list(noises), "distributions": list(dists),
            "seed": args.seed, "torch": torch.__version__, "total_seconds": total,
            "rows": [{k: _finite_or_none(v) for k, v in r.items()} for r in rows],
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=1))
    if args.plot:
        plot_cumulative(args.plot, rmse_all, list(methods), dists, noises)
    return 0


if __name__ == "__main__":
    sys.exit(main())
