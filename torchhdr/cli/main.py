"""``torchhdr`` command: run, calibrate, tonemap, list-ops, describe, validate, demo.

Every error a user can cause (bad config, unreadable stack, missing exposure) is printed as one line
``torchhdr: error: ...`` with exit status 2; in ``run`` a bad stack is reported and the others still run
(exit status 1 when any stack failed).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import pathlib
import platform
import sys
import time
from collections.abc import Sequence
from typing import Any

import torch

from .. import __version__
from ..core.errors import ConfigError, DeviceError, TorchHDRError

EXIT_OK, EXIT_SOME_FAILED, EXIT_ERROR = 0, 1, 2


# ----------------------------------------------------------------------------------------------------------------
# helpers


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError as exc:
        raise DeviceError(f"--device: expected cpu, cuda, cuda:N or auto, got {name!r}") from exc
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise DeviceError(f"--device {name}: CUDA is not available on this machine (torch {torch.__version__})")
    return dev


def _versions() -> dict[str, str]:
    out = {"torchhdr": __version__, "torch": torch.__version__, "python": platform.python_version()}
    for mod in ("kornia", "numpy", "OpenEXR", "rawpy", "yaml"):
        try:
            m = __import__(mod)
            out[mod] = str(getattr(m, "__version__", getattr(m, "VERSION", "?")))
        except Exception:  # pragma: no cover - optional info only
            out[mod] = "unavailable"
    return out


def _write_text_atomic(path: pathlib.Path, text: str) -> None:
    from ..io import atomic_write

    with atomic_write(path) as tmp:
        pathlib.Path(tmp).write_text(text, encoding="utf-8")


def _parse_exposures(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        vals = [float(eval_fraction(v)) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise ConfigError(f"--exposures: expected comma-separated seconds such as 1/30,1/8,0.5, got {text!r}") from exc
    return vals


def _threads(text: str) -> int:
    """``--threads`` value: a positive integer (argparse reports anything else as a usage error)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer number of CPU threads, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer number of CPU threads, got {n}")
    return n


def _add_threads(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--threads", type=_threads, metavar="N",
        help="CPU threads for torch's operators (default: torch's, one per core). On a machine that other work "
             "keeps busy, or with several torchhdr processes at once, fewer threads than cores run faster: every "
             "multi-threaded operator waits for its slowest thread (see README, Benchmarks)")


def eval_fraction(text: str) -> float:
    """``"1/30"`` -> 0.0333..., ``"0.5"`` -> 0.5."""
    text = text.strip()
    if "/" in text:
        num, den = text.split("/", 1)
        return float(num) / float(den)
    return float(text)


def _progress(iterable, total: int, desc: str, enabled: bool, unit: str = "stack"):
    if not enabled:
        return iterable
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return iterable
    return tqdm(iterable, total=total, desc=desc, unit=unit, file=sys.stderr)


# ----------------------------------------------------------------------------------------------------------------
# run


def run_stacks(
    pipeline,
    stack_paths: Sequence[pathlib.Path],
    out_dir: pathlib.Path,
    *,
    device: torch.device,
    exposures: list[float] | None = None,
    batch_size: int = 4,
    half: bool = False,
    bits: int = 8,
    progress: bool = True,
    collect: dict[str, dict[str, torch.Tensor]] | None = None,
) -> list[dict[str, Any]]:
    """Read each stack, run ``pipeline`` batched over stacks of equal size, write outputs. Returns statuses.

    ``collect``, when given, receives every sample key of each stack (CPU tensors) by stack name.
    """
    from ..io import batch_stacks, read_stack, write_exr, write_image

    pipeline = pipeline.to(device)
    needs_exposure = "exposure" in pipeline.inputs  # exposure fusion, e.g., takes the frames alone
    codes = takes_codes(pipeline)  # 8-bit stacks stay uint8 codes when every step reading them takes codes
    statuses: dict[str, dict[str, Any]] = {}
    loaded = []
    names_seen: dict[str, int] = {}
    for path in stack_paths:
        name = path.name
        if name in names_seen:  # two stacks with the same folder name: keep outputs apart
            names_seen[name] += 1
            name = f"{name}_{names_seen[name]}"
        else:
            names_seen[name] = 0
        st: dict[str, Any] = {"name": name, "path": str(path), "status": "pending"}
        statuses[name] = st
        t0 = time.perf_counter()
        try:
            stack = read_stack(path, exposures=exposures, require_exposure=needs_exposure, codes=codes)
            st["frames"] = len(stack.names)
            st["size"] = list(stack.images.shape[-2:])
            st["exposure_source"] = stack.metadata.get("source")
            st["read_s"] = round(time.perf_counter() - t0, 4)
            loaded.append((name, stack))
        except TorchHDRError as exc:
            st.update(status="error", error=f"{type(exc).__name__}: {exc}")

    groups: dict[tuple, list] = {}
    for name, stack in loaded:
        groups.setdefault(tuple(stack.images.shape), []).append((name, stack))
    batches = []
    for members in groups.values():
        for i in range(0, len(members), batch_size):
            batches.append(members[i:i + batch_size])

    def process(batch) -> None:
        images, exposure = batch_stacks([s for _, s in batch])
        t0 = time.perf_counter()
        sample = {"images": images.to(device)}
        if exposure is not None:
            sample["exposure"] = exposure.to(device, images.dtype if images.is_floating_point() else torch.float32)
        with torch.no_grad():
            out = pipeline(sample, return_all=collect is not None)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        elapsed = time.perf_counter() - t0
        timings = [[n, round(t / len(batch), 4)] for n, t in pipeline.last_timings]
        for b, (name, _) in enumerate(batch):
            st = statuses[name]
            written = []
            if collect is not None:
                collect[name] = {k: v[b].detach().cpu() for k, v in out.items() if isinstance(v, torch.Tensor)}
            if "radiance" in pipeline.outputs:
                p = out_dir / f"{name}.exr"
                write_exr(p, out["radiance"][b].float().cpu(), half=half)
                written.append(p.name)
            if "ldr" in pipeline.outputs:
                p = out_dir / f"{name}.png"
                write_image(p, out["ldr"][b].float().cpu().clamp(0, 1), bits=bits)
                written.append(p.name)
            if "weights" in pipeline.outputs:  # --save weights: one 8-bit map per frame
                for n, wmap in enumerate(out["weights"][b].float().cpu()):
                    p = out_dir / f"{name}_weights_{n}.png"
                    write_image(p, wmap.clamp(0, 1), bits=8)
                    written.append(p.name)
            if "flow" in pipeline.outputs:  # --save flow: Middlebury colour coding, one map per frame
                from ..flow import flow_to_color

                flows = out["flow"][b].float().cpu()
                for n, colour in enumerate(flow_to_color(flows)):
                    p = out_dir / f"{name}_flow_{n}.png"
                    write_image(p, colour.clamp(0, 1), bits=8)
                    written.append(p.name)
            if "images" in pipeline.outputs:  # --save aligned: the aligned stack, one image per frame
                from ..core.numerics import codes_to_float

                frames = codes_to_float(out["images"][b]).float().cpu()  # aligned by shifts: still uint8 codes
                for n, frame in enumerate(frames):
                    p = out_dir / f"{name}_aligned_{n}.png"
                    write_image(p, frame.clamp(0, 1), bits=bits)
                    written.append(p.name)
            st.update(status="ok", outputs=written, seconds=round(elapsed / len(batch), 4), steps=timings,
                      batch_size=len(batch))

    # TorchHDRError: bad data in a stack; RuntimeError: e.g. out of memory for one large batch. Either way the
    # batch is retried stack by stack so that only the culprit is reported and the others are still written.
    per_stack_errors = (TorchHDRError, RuntimeError)
    for batch in _progress(batches, len(batches), "stacks", progress):
        try:
            process(batch)
        except per_stack_errors as exc:
            if len(batch) == 1:
                statuses[batch[0][0]].update(status="error", error=f"{type(exc).__name__}: {exc}")
                continue
            for single in batch:  # find the culprit; the others still run
                try:
                    process([single])
                except per_stack_errors as exc1:
                    statuses[single[0]].update(status="error", error=f"{type(exc1).__name__}: {exc1}")
    return list(statuses.values())


def takes_codes(pipeline) -> bool:
    """Whether ``pipeline`` can be given 8-bit stacks as uint8 codes: every step that reads the ``images`` sample
    key is an op registered with ``codes=True`` (e.g. ``fusion.mertens``, ``align.mtb``), reading it as its
    ``images`` input. Stand-ins without steps get float stacks."""
    steps = getattr(pipeline, "steps", None)
    if not steps:
        return False
    for step in steps:
        for op_key in (*step.spec.inputs, *step.spec.optional_inputs):
            if step.in_map.get(op_key, op_key) == "images" and not (step.spec.codes and op_key == "images"):
                return False
    return True


def write_run_report(out_dir: pathlib.Path, pipe, statuses: list[dict[str, Any]], *, config: str,
                     overrides: list[str], device: torch.device, started: str, seconds: float) -> None:
    """Write ``resolved_config.yaml`` (the exact pipeline) and ``run.json`` (versions, device, per-stack status)."""
    from ..pipeline import dump_config

    _write_text_atomic(out_dir / "resolved_config.yaml", dump_config(pipe.to_config()))
    report = {
        "started": started,
        "seconds": round(seconds, 4),
        "config": config,
        "overrides": overrides,
        "device": str(device),
        "threads": torch.get_num_threads(),
        "versions": _versions(),
        "stacks": statuses,
    }
    _write_text_atomic(out_dir / "run.json", json.dumps(report, indent=2))


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


#: merge ops whose weights ``--save weights`` can expose, and the estimator of each
_WEIGHTED_MERGES = {"merge.debevec": "log", "merge.linear": "linear", "merge.robertson": "robertson"}

#: weighted steps whose weights ``--save weights`` can expose, and the op that computes them
_WEIGHT_OPS = {**dict.fromkeys(_WEIGHTED_MERGES, "merge.weights"), "fusion.mertens": "fusion.mertens_weights"}


def with_weight_maps(pipe):
    """The pipeline with ``weights`` among its outputs (``--save weights``).

    When no step writes ``weights``, a weights step is inserted just before the last merge.debevec / merge.linear /
    merge.robertson / fusion.mertens step, with that step's arguments (those the weights op takes) and input
    renames: ``merge.weights`` (its ``estimator`` from the merge), so the maps are the normalised per-frame weights
    that merge uses, or ``fusion.mertens_weights``, the exposure-fusion weights before their Gaussian pyramids.
    """
    from ..pipeline import Pipeline, get_op

    cfg = pipe.to_config()
    if not any("weights" in s.writes() for s in pipe.steps):
        idx = [i for i, s in enumerate(cfg["steps"]) if s["op"] in _WEIGHT_OPS]
        if not idx:
            raise ConfigError("--save weights: the pipeline writes no 'weights' and has no merge.debevec / "
                              "merge.linear / merge.robertson / fusion.mertens step to take them from; add a "
                              "merge.weights or fusion.mertens_weights step")
        source = cfg["steps"][idx[-1]]
        op = _WEIGHT_OPS[source["op"]]
        accepted = get_op(op).arguments()
        args = {k: v for k, v in source.get("args", {}).items() if k in accepted}
        if op == "merge.weights":
            args["estimator"] = _WEIGHTED_MERGES[source["op"]]
        step = {"op": op, "args": args}
        if "in" in source:
            step["in"] = dict(source["in"])
        cfg["steps"].insert(idx[-1], step)
    if "weights" not in cfg["outputs"]:
        cfg["outputs"].append("weights")
    return Pipeline.from_config(cfg)


def with_saved_outputs(pipe, key: str, what: str):
    """The pipeline with ``key`` among its outputs (``--save flow`` / ``--save aligned``).

    ``flow`` needs a step that writes ``flow`` (e.g. ``flow.gradient_constancy``); ``images`` (the aligned stack)
    a step that rewrites ``images`` (``align.warp``, ``deghost.sen2012``). Otherwise a ``ConfigError`` says so.
    """
    from ..pipeline import Pipeline

    if not any(key in s.writes() for s in pipe.steps):
        hint = ("flow.gradient_constancy" if key == "flow" else "align.warp or deghost.sen2012")
        raise ConfigError(f"--save {what}: no step of the pipeline writes '{key}'; add a {hint} step")
    cfg = pipe.to_config()
    if key not in cfg["outputs"]:
        cfg["outputs"].append(key)
    return Pipeline.from_config(cfg)


def cmd_run(args: argparse.Namespace) -> int:
    from ..io import find_stacks
    from ..pipeline import Pipeline

    device = _device(args.device)
    pipe = Pipeline.from_config(args.config, args.set or [])
    if "weights" in (args.save or []):
        pipe = with_weight_maps(pipe)
    if "flow" in (args.save or []):
        pipe = with_saved_outputs(pipe, "flow", "flow")
    if "aligned" in (args.save or []):
        pipe = with_saved_outputs(pipe, "images", "aligned")
    out_dir = pathlib.Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[pathlib.Path] = []
    for inp in args.inputs:
        paths.extend(find_stacks(pathlib.Path(inp)))
    t0 = time.perf_counter()
    started = _now()
    statuses = run_stacks(pipe, paths, out_dir, device=device, exposures=_parse_exposures(args.exposures),
                          batch_size=args.batch_size, half=args.half, bits=args.bits,
                          progress=not args.quiet)
    write_run_report(out_dir, pipe, statuses, config=str(args.config), overrides=list(args.set or []),
                     device=device, started=started, seconds=time.perf_counter() - t0)
    n_bad = sum(s["status"] != "ok" for s in statuses)
    for s in statuses:
        if s["status"] != "ok":
            print(f"torchhdr: stack {s['name']} ({s['path']}) failed: {s.get('error')}", file=sys.stderr)
    if not args.quiet:
        print(f"{len(statuses) - n_bad}/{len(statuses)} stacks written to {out_dir}")
    return EXIT_SOME_FAILED if n_bad else EXIT_OK


# ----------------------------------------------------------------------------------------------------------------
# calibrate

CALIBRATION_METHODS = ("debevec", "robertson", "mitsunaga_nayar", "grossberg_nayar", "lee", "badki")


def write_response_csv(path: pathlib.Path, response: torch.Tensor, delimiter: str = ",") -> None:
    """Write a (C, L) linear inverse response as L rows x C columns (channel order as the images: R, G, B)."""
    rows = response.detach().double().cpu().t().tolist()
    text = "\n".join(delimiter.join(f"{v:.9g}" for v in row) for row in rows) + "\n"
    _write_text_atomic(path, text)


def plot_response(path: pathlib.Path, response: torch.Tensor, title: str = "") -> None:
    """Draw the (C, L) inverse response curves (log10 of g over pixel value) into a PNG, one colour per channel."""
    import numpy as np
    from PIL import Image, ImageDraw

    from ..io import atomic_write

    g = response.detach().double().cpu().clamp_min(1e-12)
    c, n_levels = g.shape
    lg = torch.log10(g).numpy()
    w, h, m = 640, 480, 60
    img = Image.new("RGB", (w, h), "white")
    d = ImageDraw.Draw(img)
    lo, hi = float(np.floor(lg.min())), float(np.ceil(lg.max()))
    if hi - lo < 1:
        hi = lo + 1
    d.rectangle([m, m // 2, w - m // 2, h - m], outline="black")
    for k in range(int(lo), int(hi) + 1):
        y = (h - m) - (k - lo) / (hi - lo) * (h - m - m // 2)
        d.line([m - 4, y, m, y], fill="black")
        d.text((4, y - 6), f"1e{k}", fill="black")
    for t in range(0, 6):
        x = m + t / 5 * (w - m - m // 2)
        d.line([x, h - m, x, h - m + 4], fill="black")
        d.text((x - 8, h - m + 8), f"{t / 5:.1f}", fill="black")
    d.text((w // 2 - 60, h - 24), "pixel value z", fill="black")
    d.text((m, 8), title or "inverse response g(z) (log scale)", fill="black")
    colours = ["red", "green", "blue"] if c == 3 else ["black"] * c
    xs = m + np.linspace(0, 1, n_levels) * (w - m - m // 2)
    for ch in range(c):
        ys = (h - m) - (lg[ch] - lo) / (hi - lo) * (h - m - m // 2)
        d.line(list(zip(xs.tolist(), ys.tolist())), fill=colours[ch], width=2)
    with atomic_write(path) as tmp:
        img.save(tmp, format="PNG")


def _op_args(texts: Sequence[str] | None, example: str) -> dict[str, Any]:
    """``--set ARG=VALUE`` options of a single-op command as op arguments (values parsed as YAML)."""
    import yaml

    opts: dict[str, Any] = {}
    for text in texts or []:
        if "=" not in text:
            raise ConfigError(f"--set {text!r}: expected ARG=VALUE, e.g. {example}")
        k, v = text.split("=", 1)
        opts[k.strip()] = yaml.safe_load(v)
    return opts


def cmd_calibrate(args: argparse.Namespace) -> int:
    from ..io import read_stack
    from ..pipeline import build_op

    device = _device(args.device)
    opts = _op_args(args.set, "smoothness=20")
    op = build_op(f"calibration.{args.method}", opts, where=f"calibrate --method {args.method}").to(device)
    stack = read_stack(
        pathlib.Path(args.stack), exposures=_parse_exposures(args.exposures), require_exposure=not args.estimate_exposures
    )
    images = stack.images.unsqueeze(0).to(device)
    with torch.no_grad():
        if args.estimate_exposures:
            from ..calibration import estimate_exposure_ratios

            if args.method == "badki":  # needs no times: g(0.5) = 0.2 fixes the ambiguity, then pseudo ratios
                response = op(images, None)
                exposure = estimate_exposure_ratios(images, response)
            else:  # Mitsunaga-Nayar self-calibration of the ratios, then the chosen method with them
                exposure = estimate_exposure_ratios(images)
                response = op(images, exposure)
            ratios = ", ".join(f"{v:.6g}" for v in exposure[0].tolist())
            print(f"estimated relative exposure times (reference frame = 1; frames {', '.join(stack.names)}): {ratios}")
        else:
            exposure = stack.exposure.unsqueeze(0).to(device, images.dtype)
            response = op(images, exposure)
        response = response[0]
    # OpenCV's convention: linear inverse response scaled to 1 at mid-grey
    from ..calibration.response import ResponseLUT

    levels = response.shape[-1]
    response = ResponseLUT(response.unsqueeze(0)).normalized((levels // 2) / (levels - 1)).lut[0]  # g(128) = 1
    write_response_csv(pathlib.Path(args.out), response, delimiter=args.delimiter)
    if args.plot:
        plot_response(pathlib.Path(args.plot), response, title=f"{args.method}: {pathlib.Path(args.stack).name}")
    print(f"wrote {args.out} ({response.shape[1]} rows x {response.shape[0]} columns)"
          + (f" and {args.plot}" if args.plot else ""))
    return EXIT_OK


# ----------------------------------------------------------------------------------------------------------------
# tonemap

#: radiance files ``tonemap`` reads (suffix -> reader name)
RADIANCE_SUFFIXES = {".exr": "exr", ".hdr": "hdr", ".pic": "hdr"}


def _radiance_files(inputs: Sequence[str]) -> list[pathlib.Path]:
    """The radiance files named by ``inputs``: files as given, folders as their ``.exr`` / ``.hdr`` files in name
    order. A missing input or a folder without radiance files is a :class:`StackReadError`."""
    from ..core.errors import StackReadError

    files: list[pathlib.Path] = []
    for text in inputs:
        path = pathlib.Path(text)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in RADIANCE_SUFFIXES)
            if not found:
                raise StackReadError(f"{path}: no radiance files (expected {', '.join(RADIANCE_SUFFIXES)}) in the folder")
            files.extend(found)
        elif path.is_file():
            files.append(path)
        else:
            raise StackReadError(f"{path}: no such file or folder")
    return files


def read_radiance(path: pathlib.Path) -> torch.Tensor:
    """A radiance file as ``(C, H, W)`` float32: OpenEXR (:func:`~torchhdr.io.read_exr`) or Radiance RGBE
    (:func:`~torchhdr.io.read_hdr`), chosen by the suffix; another suffix is a :class:`StackReadError`."""
    from ..core.errors import StackReadError
    from ..io import read_exr, read_hdr

    kind = RADIANCE_SUFFIXES.get(path.suffix.lower())
    if kind is None:
        raise StackReadError(f"{path}: expected a radiance file ({', '.join(RADIANCE_SUFFIXES)}), got suffix "
                             f"{path.suffix or '(none)'!r}")
    return read_exr(path) if kind == "exr" else read_hdr(path)


def _tonemap_op(op_name: str | None, preset: str | None, sets: Sequence[str] | None):
    """The tone mapping op of ``torchhdr tonemap``: ``--op`` (short or full name; default: the preset's op, else
    ``reinhard2002``) with the preset's arguments (``configs/ops/tonemap/<preset>.yaml`` or a path) under the
    ``--set`` ones."""
    from ..pipeline import build_op
    from ..pipeline.config import preset_args, preset_op
    from ..pipeline.registry import list_ops

    names = [n for n in list_ops() if n.startswith("tonemap.")]
    if op_name is None and preset is not None:
        op_name = preset_op("tonemap", preset, pathlib.Path.cwd(), "tonemap --preset")
    full = op_name if op_name is None or op_name.startswith("tonemap.") else f"tonemap.{op_name}"
    full = full or "tonemap.reinhard2002"
    if full not in names:
        short = ", ".join(n.removeprefix("tonemap.") for n in names)
        raise ConfigError(f"tonemap --op: expected one of {short}, got {op_name!r}")
    opts = preset_args(full, preset, pathlib.Path.cwd(), "tonemap --preset") if preset else {}
    opts.update(_op_args(sets, "key=0.36"))
    return build_op(full, opts, where=f"tonemap --op {full.removeprefix('tonemap.')}")


def _sequence_chunks(n: int, size: int, temporal: object) -> list[tuple[int, int, int]]:
    """``(start, first_written, end)`` frame ranges of a sequence of ``n`` frames in batches of ``size``: an int
    window ``k`` needs the ``k - 1`` frames before a batch (they are tone mapped again, not written), so every
    frame gets the key of the whole sequence; an exponential moving average (float) needs all earlier frames, so
    the sequence is one batch."""
    if isinstance(temporal, float) and temporal > 0.0:
        return [(0, 0, n)]
    lead = temporal - 1 if isinstance(temporal, int) and temporal > 1 else 0
    return [(max(0, s - lead), s, min(n, s + size)) for s in range(0, n, size)]


def cmd_tonemap(args: argparse.Namespace) -> int:
    from ..core.errors import ShapeError
    from ..io import write_image

    device = _device(args.device)
    op = _tonemap_op(args.op, args.preset, args.set).to(device)
    config = op.get_config()
    temporal = config.get("temporal")
    if temporal not in (None, 1, 0.0) and not args.sequence:
        raise ConfigError(f"tonemap: temporal={temporal!r} smooths the key over the frames of a video; add "
                          f"--sequence (the inputs are then its frames, in order)")
    if args.batch_size < 1:
        raise ConfigError(f"--batch-size: expected >= 1, got {args.batch_size}")
    if args.format == "jpg" and args.bits != 8:
        raise ConfigError(f"--bits {args.bits}: JPEG files are 8-bit; use --format png or tif for 16 bits")
    files = _radiance_files(args.inputs)
    out_dir = pathlib.Path(args.out)
    targets: dict[pathlib.Path, pathlib.Path] = {}
    for f in files:
        dst = out_dir / f"{f.stem}.{args.format}"
        if dst in targets:
            raise ConfigError(f"tonemap: {targets[dst]} and {f} would both be written to {dst}")
        targets[dst] = f
    out_dir.mkdir(parents=True, exist_ok=True)
    t0, started = time.perf_counter(), _now()
    statuses = [{"input": str(f), "output": dst.name, "status": "pending"} for dst, f in targets.items()]

    def write(i: int, ldr: torch.Tensor) -> None:
        write_image(out_dir / statuses[i]["output"], ldr.float().cpu().clamp(0, 1), bits=args.bits)
        statuses[i]["status"] = "ok"

    if args.sequence:  # one video, in batches: only a batch (and the frames its window re-reads) in memory
        frames: dict[int, torch.Tensor] = {}
        shape = None
        chunks = _sequence_chunks(len(files), args.batch_size, temporal)
        for j, (start, first, end) in enumerate(_progress(chunks, len(chunks), "frames", not args.quiet, "batch")):
            for i in range(start, end):
                if i not in frames:
                    frames[i] = read_radiance(files[i])
                    shape = shape or (files[i], tuple(frames[i].shape))
                    if tuple(frames[i].shape) != shape[1]:
                        raise ShapeError(f"tonemap --sequence: {files[i]} is {tuple(frames[i].shape)}, the first "
                                         f"frame {shape[0]} {shape[1]}; the frames of a sequence must have one size")
            with torch.no_grad():
                ldr = op(torch.stack([frames[i] for i in range(start, end)]).to(device))
            for i in range(first, end):
                write(i, ldr[i - start])
            keep = chunks[j + 1][0] if j + 1 < len(chunks) else end  # the next batch's first frame
            for i in [k for k in frames if k < keep]:
                del frames[i]
    else:  # independent images: a bad one is reported, the others still run
        for i, f in enumerate(_progress(files, len(files), "images", not args.quiet, "image")):
            try:
                with torch.no_grad():
                    write(i, op(read_radiance(f).unsqueeze(0).to(device))[0])
            except (TorchHDRError, RuntimeError) as exc:
                statuses[i].update(status="error", error=f"{type(exc).__name__}: {exc}")
    report = {"started": started, "seconds": round(time.perf_counter() - t0, 4), "op": op.op_name,
              "args": config, "sequence": bool(args.sequence), "device": str(device),
              "threads": torch.get_num_threads(), "versions": _versions(), "images": statuses}
    _write_text_atomic(out_dir / "tonemap.json", json.dumps(report, indent=2, default=str))
    bad = [s for s in statuses if s["status"] != "ok"]
    for s in bad:
        print(f"torchhdr: {s['input']} failed: {s.get('error')}", file=sys.stderr)
    if not args.quiet:
        print(f"{len(statuses) - len(bad)}/{len(statuses)} images written to {out_dir}")
    return EXIT_SOME_FAILED if bad else EXIT_OK


# ----------------------------------------------------------------------------------------------------------------
# registry and config verbs


def cmd_list_ops(args: argparse.Namespace) -> int:
    from ..pipeline import get_op, list_ops

    for name in list_ops():
        spec = get_op(name)
        print(f"{name:28s} {', '.join(spec.inputs):34s} -> {', '.join(spec.outputs):18s} {spec.summary}")
    return EXIT_OK


def cmd_describe(args: argparse.Namespace) -> int:
    from ..pipeline import describe_op

    print(describe_op(args.op))
    return EXIT_OK


def cmd_validate(args: argparse.Namespace) -> int:
    from ..pipeline import Pipeline, dump_config

    pipe = Pipeline.from_config(args.config, args.set or [])
    print(f"{args.config}: OK ({len(pipe.steps)} steps: {' -> '.join(s.spec.name for s in pipe.steps)})")
    if args.show:
        print(dump_config(pipe.to_config()), end="")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------------------------
# demo


def cmd_demo(args: argparse.Namespace) -> int:
    import yaml

    from .. import metrics
    from ..io import read_exr, write_image
    from ..pipeline import Pipeline
    from ..testing import synthetic_stack

    device = _device(args.device)
    out_dir = pathlib.Path(args.out)
    stack_dir = out_dir / "demo_stack"
    gen = torch.Generator().manual_seed(args.seed)
    syn = synthetic_stack(batch=1, frames=3, height=args.height, width=args.width, stops=2.0,
                          response="sigmoid", noise=(0.002, 0.001), bits=8, generator=gen)
    names = []
    for n in range(syn.images.shape[1]):
        name = f"frame_{n}.png"
        write_image(stack_dir / name, syn.images[0, n], bits=8)
        names.append(name)
    sidecar = {"images": names, "exposure_times": [float(t) for t in syn.exposure[0].tolist()], "reference": 1}
    _write_text_atomic(stack_dir / "stack.yaml", yaml.safe_dump(sidecar, sort_keys=False))

    pipe = Pipeline.from_config(args.config, args.set or [])
    results: dict[str, dict[str, torch.Tensor]] = {}
    started, t0 = _now(), time.perf_counter()
    st = run_stacks(pipe, [stack_dir], out_dir, device=device, progress=False, collect=results)[0]
    write_run_report(out_dir, pipe, [st], config=str(args.config), overrides=list(args.set or []), device=device,
                     started=started, seconds=time.perf_counter() - t0)
    if st["status"] != "ok":
        raise TorchHDRError(f"demo pipeline failed: {st.get('error')}")
    full = results[st["name"]]
    radiance = read_exr(out_dir / f"{st['name']}.exr")[None]
    truth = syn.radiance.float()
    lines = [
        f"torchhdr {__version__} demo ({_dt.datetime.now().isoformat(timespec='seconds')}, device {device})",
        f"scene: synthetic {args.width}x{args.height}, 3 exposures 2 stops apart "
        f"({', '.join(f'{t:.4g}' for t in syn.exposure[0].tolist())} s), sigmoid response, 8-bit, noise",
        f"pipeline: {' -> '.join(s.spec.name for s in pipe.steps)}",
        f"outputs: {', '.join(st['outputs'])} in {out_dir}",
        f"time: {st['seconds']:.3f} s for the pipeline",
        f"PSNR-mu of the radiance vs ground truth: {float(metrics.psnr_mu(radiance, truth)[0]):.2f} dB",
        f"PSNR-L  of the radiance vs ground truth: {float(metrics.psnr_l(radiance, truth)[0]):.2f} dB",
    ]
    if "response" in full:
        rmse = float(metrics.inverse_crf_rmse(full["response"][None].float(), syn.inverse_response.float())[0])
        lines.append(f"inverse-CRF RMSE of the calibrated response: {rmse:.4f}")
    report = "\n".join(lines) + "\n"
    _write_text_atomic(out_dir / "report.txt", report)
    print(report, end="")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------------------------
# parser


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="torchhdr", description="HDR reconstruction from exposure stacks (PyTorch).")
    p.add_argument("--version", action="version", version=f"torchhdr {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="run a pipeline config on stack folders")
    r.add_argument("config", help="pipeline YAML file or shipped pipeline name (e.g. merge_debevec)")
    r.add_argument("inputs", nargs="+", metavar="INPUT", help="a stack folder or a folder of stack folders")
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override, e.g. steps.0.args.samples=100, or an op preset: steps.0.preset=opencv")
    r.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto (default cpu)")
    r.add_argument("--exposures", help="comma-separated exposure times in seconds (if no stack.yaml / EXIF)")
    r.add_argument("--batch-size", type=int, default=4, help="stacks of one size run together (default 4)")
    r.add_argument("--half", action="store_true", help="write half-float EXR (default float32)")
    r.add_argument("--bits", type=int, choices=(8, 16), default=8, help="bit depth of the PNG display image")
    r.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    r.add_argument("--save", action="append", choices=("weights", "flow", "aligned"), metavar="WHAT",
                   help="also write 'weights': <stack>_weights_<n>.png, the merge's (or exposure fusion's) "
                        "normalised weights of frame n as 8-bit grey (RGB for per-channel weights) maps; 'flow': "
                        "<stack>_flow_<n>.png, the flow of frame n to the reference in the Middlebury colour "
                        "coding; 'aligned': "
                        "<stack>_aligned_<n>.png, frame n after alignment (align.warp / deghost.sen2012). Repeatable")
    _add_threads(r)
    r.set_defaults(func=cmd_run)

    c = sub.add_parser("calibrate", help="recover the camera response of a stack")
    c.add_argument("stack", help="stack folder")
    c.add_argument("--method", choices=CALIBRATION_METHODS, default="debevec")
    c.add_argument("--out", required=True, help="CSV file: L rows x C columns, g scaled to 1 at mid-grey")
    c.add_argument("--plot", help="also draw the curves into this PNG")
    c.add_argument("--set", action="append", metavar="ARG=VALUE", help="op argument, e.g. smoothness=20")
    c.add_argument("--exposures", help="comma-separated exposure times in seconds")
    c.add_argument(
        "--estimate-exposures",
        action="store_true",
        help="ignore / do without exposure times: estimate relative ones from the images (badki: pseudo exposure "
        "ratios from its curve; other methods: Mitsunaga-Nayar self-calibration first) and print them",
    )
    c.add_argument("--delimiter", default=",", help="CSV delimiter (default ',')")
    c.add_argument("--device", default="cpu")
    _add_threads(c)
    c.set_defaults(func=cmd_calibrate)

    t = sub.add_parser("tonemap", help="tone map radiance files (EXR / Radiance HDR) into display images")
    t.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="an .exr / .hdr file, or a folder of them (read in name order)")
    t.add_argument("--out", required=True, help="output folder: <name>.<format> per input, and tonemap.json")
    t.add_argument("--op", help="reinhard2002 (default), reinhard2002_local, reinhard2005, drago2003, kim_hong2006, "
                                "log or gamma")
    t.add_argument("--preset", help="op preset: configs/ops/tonemap/<NAME>.yaml (drago_opencv, reinhard2005_opencv, "
                                    "kim_hong2006_global, reinhard2002_video) or a YAML path; names its op unless --op "
                                    "is given")
    t.add_argument("--set", action="append", metavar="ARG=VALUE", help="op argument, e.g. key=0.36 (repeatable)")
    t.add_argument("--sequence", action="store_true",
                   help="the inputs are the frames of one video, in order: processed in batches that carry the "
                        "temporal key smoothing (temporal=K: exact for any --batch-size; a float memory: one batch)")
    t.add_argument("--batch-size", type=int, default=16, help="frames per batch with --sequence (default 16)")
    t.add_argument("--format", choices=("png", "tif", "jpg"), default="png", help="output format (default png)")
    t.add_argument("--bits", type=int, choices=(8, 16), default=8,
                   help="bit depth of the outputs (default 8; 16 for png and tif)")
    t.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto (default cpu)")
    t.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    _add_threads(t)
    t.set_defaults(func=cmd_tonemap)

    lo = sub.add_parser("list-ops", help="list registered ops")
    lo.set_defaults(func=cmd_list_ops)

    d = sub.add_parser("describe", help="describe one op: keys, capabilities, arguments")
    d.add_argument("op")
    d.set_defaults(func=cmd_describe)

    v = sub.add_parser("validate", help="check a pipeline config without running it")
    v.add_argument("config")
    v.add_argument("--set", action="append", metavar="KEY=VALUE")
    v.add_argument("--show", action="store_true", help="print the resolved config")
    v.set_defaults(func=cmd_validate)

    dm = sub.add_parser("demo", help="run the default pipeline on a built-in synthetic scene")
    dm.add_argument("--out", default="torchhdr_demo", help="output folder (default ./torchhdr_demo)")
    dm.add_argument("--config", default="merge_debevec", help="pipeline (default merge_debevec)")
    dm.add_argument("--set", action="append", metavar="KEY=VALUE")
    dm.add_argument("--width", type=int, default=384)
    dm.add_argument("--height", type=int, default=256)
    dm.add_argument("--seed", type=int, default=0)
    dm.add_argument("--device", default="cpu")
    _add_threads(dm)
    dm.set_defaults(func=cmd_demo)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    threads = getattr(args, "threads", None)
    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        return int(args.func(args))
    except TorchHDRError as exc:
        print(f"torchhdr: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:  # pragma: no cover
        print("torchhdr: interrupted", file=sys.stderr)
        return 130
    finally:  # main() is also called in-process (tests, scripts): leave the caller's setting as it was
        if threads is not None:
            torch.set_num_threads(previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
