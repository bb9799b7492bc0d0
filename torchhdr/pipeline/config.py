"""YAML pipeline configs (schema version 1): load, validate, presets, ``--set`` overrides, dump.

Schema::

    version: 1
    name: optional text
    description: optional text
    inputs: [images, exposure]
    steps:
      - op: calibration.debevec
        preset: name-or-path   # optional: argument presets (configs/ops/<area>/<name>.yaml or a path)
        args: {samples: 70}
        in: {op_key: sample_key}    # optional renames
        out: {op_key: sample_key}
    outputs: [radiance, ldr]

Argument precedence: op defaults < preset file < step ``args`` < ``--set`` overrides. An override
``steps.N.preset=NAME`` (e.g. ``--set steps.0.preset=opencv``) applies that preset to step N on top of the step's
``args`` (the user's ``--set`` outranks the file), below the other ``--set`` overrides; overrides of a step's
``op`` or of its whole ``args`` apply before it (``--set steps.2.op=tonemap.drago2003 --set steps.2.args={}
--set steps.2.preset=drago_opencv`` swaps the operator). Files are read with ``yaml.safe_load``; YAML never names
Python import paths.
"""

from __future__ import annotations

import copy
import pathlib
from collections.abc import Iterable
from typing import Any

import yaml

from ..core.errors import ConfigError

__all__ = [
    "CONFIG_DIR",
    "TOP_KEYS",
    "STEP_KEYS",
    "load_config",
    "validate_config",
    "apply_overrides",
    "resolve_presets",
    "resolve_config_path",
    "dump_config",
    "shipped_configs",
]

CONFIG_DIR = pathlib.Path(__file__).resolve().parents[1] / "configs"
TOP_KEYS = ("version", "name", "description", "inputs", "steps", "outputs")
STEP_KEYS = ("op", "preset", "args", "in", "out")


def shipped_configs() -> dict[str, pathlib.Path]:
    """Shipped pipeline configs by name (``configs/pipelines/<name>.yaml``)."""
    return {p.stem: p for p in sorted((CONFIG_DIR / "pipelines").glob("*.yaml"))}


def resolve_config_path(name_or_path: str | pathlib.Path) -> pathlib.Path:
    """A config file path, or the name of a shipped pipeline (``merge_debevec``)."""
    p = pathlib.Path(name_or_path)
    if p.is_file():
        return p
    shipped = shipped_configs()
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    raise ConfigError(
        f"config {str(name_or_path)!r}: no such file and not a shipped pipeline; shipped: {', '.join(shipped)}"
    )


def _read_yaml(path: pathlib.Path, what: str) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot read ({exc.strerror or exc})") from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{what} {path}: invalid YAML: {exc}") from exc


def load_config(source: str | pathlib.Path | dict[str, Any], overrides: Iterable[str] = ()) -> dict[str, Any]:
    """Load a pipeline config (path, shipped name or dict), resolve presets, apply ``--set`` overrides, validate.

    Returns a new dict in canonical form (every step has ``op`` and ``args``; presets merged into ``args``).

    Raises:
        ConfigError: unreadable file, invalid YAML, unknown keys (listing the valid ones), bad override.
    """
    if isinstance(source, dict):
        cfg = copy.deepcopy(source)
        base = pathlib.Path.cwd()
        where = "config"
    else:
        path = resolve_config_path(source)
        cfg = _read_yaml(path, "config")
        base = path.parent
        where = f"config {path}"
    cfg = validate_config(cfg, where=where)
    cfg = resolve_presets(cfg, base=base, where=where)
    overrides = list(overrides)
    presets = [o for o in overrides if _is_step_override(o, "preset")]
    # a step's op and its whole args mapping first: a preset given with them applies to the new op, over them
    ops = [o for o in overrides if _is_step_override(o, "op") or _is_step_override(o, "args")]
    cfg = apply_overrides(cfg, ops)
    for text in presets:  # --set steps.N.preset=NAME: over the step's args, under the other overrides
        parts, name = _parse_override(text)
        step = cfg["steps"][_index(cfg["steps"], parts[1], text)]
        if not isinstance(name, str):
            raise ConfigError(f"override {text!r}: a preset is a name or path, got {name!r}")
        step["args"] = {**step["args"], **preset_args(step["op"], name, pathlib.Path.cwd(), where)}
    cfg = apply_overrides(cfg, [o for o in overrides if o not in presets and o not in ops])
    return validate_config(cfg, where=where)


def _is_step_override(text: str, field: str) -> bool:
    """Whether ``text`` is ``steps.N.<field>=...``."""
    key = text.split("=", 1)[0].strip().split(".")
    return len(key) == 3 and key[0] == "steps" and key[2] == field


def validate_config(cfg: Any, *, where: str = "config") -> dict[str, Any]:
    """Check the schema (keys and types, not the ops themselves — :class:`Pipeline` checks those)."""
    if not isinstance(cfg, dict):
        raise ConfigError(f"{where}: expected a mapping with keys {', '.join(TOP_KEYS)}, got {type(cfg).__name__}")
    unknown = sorted(set(map(str, cfg)) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; valid keys: {', '.join(TOP_KEYS)}")
    version = cfg.get("version", 1)
    if version != 1:
        raise ConfigError(f"{where}: unsupported version {version!r}; supported: 1")
    out: dict[str, Any] = {"version": 1}
    for k in ("name", "description"):
        if k in cfg:
            out[k] = str(cfg[k])
    for k in ("inputs", "outputs"):
        v = cfg.get(k)
        if not isinstance(v, list) or not v or not all(isinstance(s, str) for s in v):
            raise ConfigError(f"{where}: '{k}' must be a non-empty list of sample keys, got {v!r}")
        out[k] = list(v)
    steps = cfg.get("steps")
    if not isinstance(steps, list) or not steps:
        raise ConfigError(f"{where}: 'steps' must be a non-empty list of steps, got {steps!r}")
    out["steps"] = []
    for i, step in enumerate(steps):
        sw = f"{where}: step {i}"
        if not isinstance(step, dict):
            raise ConfigError(f"{sw}: expected a mapping with 'op', got {step!r}")
        unknown = sorted(set(map(str, step)) - set(STEP_KEYS))
        if unknown:
            raise ConfigError(f"{sw}: unknown key(s) {', '.join(unknown)}; valid keys: {', '.join(STEP_KEYS)}")
        if not isinstance(step.get("op"), str):
            raise ConfigError(f"{sw}: 'op' must be an op name such as 'merge.debevec', got {step.get('op')!r}")
        s: dict[str, Any] = {"op": step["op"]}
        if "preset" in step:
            if not isinstance(step["preset"], str):
                raise ConfigError(f"{sw} ({step['op']}): 'preset' must be a name or path, got {step['preset']!r}")
            s["preset"] = step["preset"]
        args = step.get("args") or {}
        if not isinstance(args, dict):
            raise ConfigError(f"{sw} ({step['op']}): 'args' must be a mapping, got {args!r}")
        s["args"] = dict(args)
        for k in ("in", "out"):
            if k in step:
                m = step[k]
                if not isinstance(m, dict) or not all(isinstance(a, str) and isinstance(b, str) for a, b in m.items()):
                    raise ConfigError(f"{sw} ({step['op']}): '{k}' must map op keys to sample keys, got {m!r}")
                s[k] = dict(m)
        out["steps"].append(s)
    return out


def resolve_presets(cfg: dict[str, Any], *, base: pathlib.Path, where: str = "config") -> dict[str, Any]:
    """Merge each step's ``preset`` (a YAML mapping of arguments) under its ``args``; removes ``preset``."""
    cfg = copy.deepcopy(cfg)
    for i, step in enumerate(cfg["steps"]):
        name = step.pop("preset", None)
        if name is None:
            continue
        step["args"] = {**preset_args(step["op"], name, base, f"{where}: step {i}"), **step.get("args", {})}
    return cfg


def preset_path(area: str, name: str, base: pathlib.Path, where: str) -> pathlib.Path:
    """The file of op preset ``name`` for ops of ``area`` (e.g. ``tonemap``): a path relative to ``base``, or a
    shipped ``configs/ops/<area>/<name>.yaml``; a :class:`ConfigError` listing the shipped ones otherwise."""
    candidates = [base / name, CONFIG_DIR / "ops" / area / f"{name}.yaml", CONFIG_DIR / "ops" / area / name]
    path = next((p for p in candidates if p.is_file()), None)
    if path is None:
        avail = sorted(p.stem for p in (CONFIG_DIR / "ops" / area).glob("*.yaml"))
        raise ConfigError(f"{where}: preset {name!r} not found; presets for '{area}': {', '.join(avail) or 'none'}")
    return path


def preset_op(area: str, name: str, base: pathlib.Path, where: str) -> str | None:
    """The op a preset file names in its ``op`` field (None when it has none or is a bare mapping of arguments)."""
    doc = _read_yaml(preset_path(area, name, base, where), "preset")
    op = doc.get("op") if isinstance(doc, dict) and "args" in doc else None
    return op if isinstance(op, str) else None


def preset_args(op: str, name: str, base: pathlib.Path, where: str) -> dict[str, Any]:
    """The arguments of preset ``name`` (a path relative to ``base``, or ``configs/ops/<area>/<name>.yaml``)."""
    path = preset_path(op.split(".")[0], name, base, f"{where} ({op})")
    preset = _read_yaml(path, "preset")
    if isinstance(preset, dict) and set(preset) <= {"op", "args", "description"} and "args" in preset:
        if "op" in preset and preset["op"] != op:
            raise ConfigError(f"preset {path}: is for op {preset['op']!r}, used by {where} ({op})")
        preset = preset["args"]
    if not isinstance(preset, dict):
        raise ConfigError(f"preset {path}: expected a mapping of arguments, got {type(preset).__name__}")
    return dict(preset)


def _parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected KEY=VALUE such as steps.1.args.max_bits=5")
    key, value = text.split("=", 1)
    parts = [p for p in key.strip().split(".")]
    if not parts or any(not p for p in parts):
        raise ConfigError(f"override {text!r}: empty key segment in {key!r}")
    try:
        parsed = yaml.safe_load(value) if value.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(f"override {text!r}: value is not valid YAML: {exc}") from exc
    return parts, parsed


def apply_overrides(cfg: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Apply ``--set`` overrides ``KEY=VALUE`` (dotted keys, list indices as ints, values parsed as YAML).

    Example: ``steps.1.args.smoothness=20`` or ``outputs=[radiance]``. A step may also be addressed by its op name:
    ``steps.merge.debevec.args.weights=opencv`` is not supported (ambiguous); use indices.

    Raises:
        ConfigError: malformed override, index out of range, or a path through a non-container.
    """
    cfg = copy.deepcopy(cfg)
    for text in overrides:
        parts, value = _parse_override(text)
        if _is_step_override(text, "preset"):
            raise ConfigError(f"override {text!r}: presets are resolved by load_config (Pipeline.from_config, "
                              "torchhdr run --set); apply_overrides takes argument values only")
        node: Any = cfg
        for j, p in enumerate(parts[:-1]):
            node = _descend(node, p, text, create=j >= 2)
        last = parts[-1]
        if isinstance(node, list):
            idx = _index(node, last, text)
            node[idx] = value
        elif isinstance(node, dict):
            node[last] = value
        else:
            raise ConfigError(f"override {text!r}: {'.'.join(parts[:-1])} is not a mapping or list")
    return cfg


def _index(node: list, p: str, text: str) -> int:
    try:
        idx = int(p)
    except ValueError:
        raise ConfigError(f"override {text!r}: {p!r} must be a list index (0..{len(node) - 1})") from None
    if not -len(node) <= idx < len(node):
        raise ConfigError(f"override {text!r}: index {idx} out of range; the list has {len(node)} entries")
    return idx


def _descend(node: Any, p: str, text: str, *, create: bool) -> Any:
    if isinstance(node, list):
        return node[_index(node, p, text)]
    if isinstance(node, dict):
        if p not in node:
            if not create:
                raise ConfigError(f"override {text!r}: no key {p!r}; available: {', '.join(map(str, node))}")
            node[p] = {}
        return node[p]
    raise ConfigError(f"override {text!r}: cannot descend into {p!r} of a {type(node).__name__}")


def dump_config(cfg: dict[str, Any]) -> str:
    """The config as YAML text (key order kept)."""
    return yaml.safe_dump(cfg, sort_keys=False, default_flow_style=None)
