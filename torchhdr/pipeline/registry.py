"""Public face of the op registry: ``list_ops``, ``get_op``, ``build_op``, ``describe_op``.

Op areas register themselves (``torchhdr.core.registry.register_op``) when imported; this module imports them all
so that the table is complete.
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any

from ..core.errors import ConfigError, TorchHDRError
from ..core.registry import HDROp, OpSpec, lookup_op, registered_ops, validate_kwargs

__all__ = ["list_ops", "get_op", "build_op", "describe_op", "OpSpec"]

#: op areas whose import registers ops
OP_AREAS = ("align", "flow", "calibration", "imf", "merge", "fusion", "tonemap", "patchmatch", "deghost")


def _load_all() -> None:
    for area in OP_AREAS:
        importlib.import_module(f"torchhdr.{area}")


def list_ops() -> list[str]:
    """Names of all registered ops, sorted (``area.method``)."""
    _load_all()
    return list(registered_ops())


def get_op(name: str) -> OpSpec:
    """The :class:`OpSpec` of ``name``. Raises :class:`RegistryError` listing the valid names."""
    _load_all()
    return lookup_op(name)


def build_op(name: str, args: dict[str, Any] | None = None, *, where: str | None = None) -> HDROp:
    """Instantiate op ``name`` with ``args``.

    Raises:
        RegistryError: unknown op (lists the valid ones).
        ConfigError: unknown argument (lists the valid ones) or a bad argument value; ``where`` (e.g.
            ``"step 2 (merge.debevec)"``) prefixes the message.
    """
    spec = get_op(name)
    args = dict(args or {})
    where = where or f"op {name}"
    if not all(isinstance(k, str) for k in args):
        raise ConfigError(f"{where}: argument names must be strings, got {list(args)}")
    validate_kwargs(spec.cls, args, where)
    try:
        return spec.cls(**args)
    except TorchHDRError as exc:
        raise type(exc)(f"{where}: {exc}") from exc
    except TypeError as exc:  # e.g. a missing required argument
        raise ConfigError(f"{where}: {exc}") from exc


def describe_op(name: str) -> str:
    """Human-readable description: summary, sample keys, capabilities, arguments with defaults, docstring."""
    spec = get_op(name)
    lines = [f"{spec.name}  ({spec.cls.__module__}.{spec.cls.__qualname__})", f"  {spec.summary}", ""]
    lines.append(f"  reads:   {', '.join(spec.inputs)}" + (
        f"  (optional: {', '.join(spec.optional_inputs)})" if spec.optional_inputs else ""))
    lines.append(f"  writes:  {', '.join(spec.outputs)}")
    caps = [c for c in ("differentiable", "compilable", "deterministic") if getattr(spec, c)]
    if spec.codes:
        caps.append("uint8 codes")
    lines.append(f"  capabilities: {', '.join(caps) or 'none'}")
    lines.append("  arguments:")
    for arg, default in spec.arguments().items():
        shown = "(required)" if default is inspect.Parameter.empty else repr(default)
        lines.append(f"    {arg} = {shown}")
    doc = inspect.getdoc(spec.function) if spec.function is not None else inspect.getdoc(spec.cls)
    if doc:
        lines += ["", *("  " + ln for ln in doc.splitlines())]
    return "\n".join(lines)
