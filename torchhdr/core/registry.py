"""Op registry and the base class of every registered module.

Ops register with :func:`register_op` under ``<area>.<method>``, stating the sample keys they read and write and
their capabilities. The registry lives in ``core`` (not ``pipeline``) so that op areas can register themselves
without importing the pipeline layer; :mod:`torchhdr.pipeline.registry` is the public face (``list_ops``,
``get_op``, ``build_op``).
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from .errors import ConfigError, RegistryError

__all__ = ["OpSpec", "HDROp", "register_op", "registered_ops", "lookup_op"]


@dataclasses.dataclass(frozen=True)
class OpSpec:
    """What the registry knows about one op.

    Attributes:
        name: ``<area>.<method>``.
        cls: the ``nn.Module`` class.
        function: the functional form the module calls (its keyword-only arguments are the module's arguments).
        inputs: sample keys passed positionally to ``forward``, in order.
        optional_inputs: sample keys passed as keywords when present in the sample.
        outputs: sample keys written, in the order ``forward`` returns them.
        differentiable / compilable / deterministic: capabilities.
        codes: the ``images`` input may also be uint8 8-bit codes ``z = 255 x`` (as read from 8-bit files), with
            the result of the float frames ``z / 255`` (bit for bit; for the merges, whose fast path looks the
            codes up in tables computed by the float path's own operations, to float32 rounding: ATen's
            vectorised and scalar loops can round ``log`` or a fused multiply-add an ulp apart; an ``images``
            output that only moves pixels, as ``align.warp`` by shifts, stays codes: those of that result);
            ``torchhdr run`` then reads 8-bit stacks as codes when every step that reads ``images`` says so (a
            quarter of the memory, no float conversion pass).
        summary: first docstring line.
    """

    name: str
    cls: type
    function: Callable[..., Any] | None
    inputs: tuple[str, ...]
    optional_inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    differentiable: bool
    compilable: bool
    deterministic: bool
    summary: str
    codes: bool = False

    def arguments(self) -> dict[str, Any]:
        """Constructor arguments and their defaults (``inspect.Parameter.empty`` when required)."""
        sig = inspect.signature(self.cls.__init__)
        return {
            k: p.default
            for k, p in sig.parameters.items()
            if k != "self" and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
        }


_REGISTRY: dict[str, OpSpec] = {}


def register_op(
    name: str,
    *,
    inputs: tuple[str, ...],
    outputs: tuple[str, ...],
    function: Callable[..., Any] | None = None,
    optional_inputs: tuple[str, ...] = (),
    differentiable: bool = False,
    compilable: bool = False,
    deterministic: bool = True,
    codes: bool = False,
) -> Callable[[type], type]:
    """Class decorator that registers an :class:`HDROp` subclass under ``name``.

    Raises:
        RegistryError: when ``name`` is already registered or is not ``<area>.<method>``.
    """
    if name.count(".") != 1 or not all(name.split(".")):
        raise RegistryError(f"op name must be '<area>.<method>', got {name!r}")

    def deco(cls: type) -> type:
        if name in _REGISTRY and _REGISTRY[name].cls is not cls:
            raise RegistryError(f"op {name!r} is already registered by {_REGISTRY[name].cls.__qualname__}")
        doc = (cls.__doc__ or "").strip().splitlines()
        _REGISTRY[name] = OpSpec(
            name=name,
            cls=cls,
            function=function,
            inputs=tuple(inputs),
            optional_inputs=tuple(optional_inputs),
            outputs=tuple(outputs),
            differentiable=differentiable,
            compilable=compilable,
            deterministic=deterministic,
            summary=doc[0] if doc else "",
            codes=codes,
        )
        cls.op_name = name  # type: ignore[attr-defined]
        return cls

    return deco


def registered_ops() -> dict[str, OpSpec]:
    """The registry table (name -> spec), sorted by name."""
    return dict(sorted(_REGISTRY.items()))


def lookup_op(name: str) -> OpSpec:
    """Spec of ``name``; unknown names raise :class:`RegistryError` listing the valid ones."""
    try:
        return _REGISTRY[name]
    except KeyError:
        valid = ", ".join(sorted(_REGISTRY))
        raise RegistryError(f"unknown op {name!r}; valid ops: {valid}") from None


class HDROp(nn.Module):
    """Base of registered modules: stores validated arguments, shows them, and returns them from ``get_config``.

    Subclasses validate their arguments in ``__init__`` and call ``self._store_config(**kwargs)`` with exactly the
    keyword arguments of their functional form, then call that function in ``forward``.
    """

    op_name: str = ""

    def _store_config(self, **config: Any) -> None:
        self._config = dict(config)

    def get_config(self) -> dict[str, Any]:
        """The constructor arguments (equal to the functional form's keyword arguments)."""
        return dict(getattr(self, "_config", {}))

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={_short(v)}" for k, v in self.get_config().items())


def _short(v: Any) -> str:
    if isinstance(v, torch.Tensor):
        return f"tensor{tuple(v.shape)}"
    if isinstance(v, torch.Generator):
        return "Generator"
    return repr(v)


def validate_kwargs(cls: type, kwargs: dict[str, Any], where: str) -> None:
    """Raise :class:`ConfigError` listing valid arguments when ``kwargs`` has unknown keys for ``cls``."""
    sig = inspect.signature(cls.__init__)
    valid = [k for k in sig.parameters if k != "self"]
    unknown = sorted(set(kwargs) - set(valid))
    if unknown:
        raise ConfigError(f"{where}: unknown argument(s) {', '.join(unknown)}; valid arguments: {', '.join(valid)}")
