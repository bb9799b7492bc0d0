"""``Step`` and ``Pipeline``: an ``nn.Module`` that runs registered ops over a sample dict.

The pipeline checks the data flow when it is built ("step 2 (merge.debevec) needs 'response'; available: images,
exposure") before any tensor is touched, round-trips :meth:`Pipeline.to_config`, and moves with ``.to(device)``.
"""

from __future__ import annotations

import copy
import pathlib
import time
from collections.abc import Iterable, Mapping
from typing import Any

import torch
from torch import nn

from ..core.errors import ConfigError, ShapeError, TorchHDRError
from ..core.keys import ALL_KEYS
from ..core.registry import HDROp, OpSpec
from .config import load_config
from .registry import build_op, get_op

__all__ = ["Step", "Pipeline"]


class Step(nn.Module):
    """One pipeline step: a registered op plus the renames between its keys and the sample's keys.

    Args:
        op: op name (``merge.debevec``).
        args: constructor arguments.
        in_map: ``{op_key: sample_key}`` renames of inputs.
        out_map: ``{op_key: sample_key}`` renames of outputs.
        index: position in the pipeline (for messages).
    """

    def __init__(
        self,
        op: str,
        args: Mapping[str, Any] | None = None,
        *,
        in_map: Mapping[str, str] | None = None,
        out_map: Mapping[str, str] | None = None,
        index: int = 0,
    ) -> None:
        super().__init__()
        self.where = f"step {index} ({op})"
        self.spec: OpSpec = get_op(op)
        self.args = dict(args or {})
        self.in_map = dict(in_map or {})
        self.out_map = dict(out_map or {})
        for kind, mapping, keys in (
            ("in", self.in_map, self.spec.inputs + self.spec.optional_inputs),
            ("out", self.out_map, self.spec.outputs),
        ):
            bad = sorted(set(mapping) - set(keys))
            if bad:
                raise ConfigError(
                    f"{self.where}: '{kind}' renames unknown op key(s) {', '.join(bad)}; the op's {kind}put keys: "
                    f"{', '.join(keys)}"
                )
        self.op: HDROp = build_op(op, self.args, where=self.where)

    def reads(self) -> list[str]:
        """Required sample keys."""
        return [self.in_map.get(k, k) for k in self.spec.inputs]

    def reads_optional(self) -> list[str]:
        return [self.in_map.get(k, k) for k in self.spec.optional_inputs]

    def writes(self) -> list[str]:
        return [self.out_map.get(k, k) for k in self.spec.outputs]

    def forward(self, sample: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        missing = [k for k in self.reads() if k not in sample]
        if missing:
            raise ConfigError(
                f"{self.where} needs {', '.join(map(repr, missing))}; available: {', '.join(sample) or 'nothing'}"
            )
        args = [sample[k] for k in self.reads()]
        kwargs = {
            op_key: sample[self.in_map.get(op_key, op_key)]
            for op_key in self.spec.optional_inputs
            if self.in_map.get(op_key, op_key) in sample
        }
        try:
            result = self.op(*args, **kwargs)
        except TorchHDRError as exc:
            raise type(exc)(f"{self.where}: {exc}") from exc
        if len(self.spec.outputs) == 1:
            result = (result,)
        if not isinstance(result, tuple) or len(result) != len(self.spec.outputs):
            raise ShapeError(f"{self.where}: op returned {type(result).__name__}, expected {len(self.spec.outputs)} "
                             f"tensors for {', '.join(self.spec.outputs)}")
        out = dict(sample)
        for key, value in zip(self.writes(), result):
            out[key] = value
        return out

    def to_config(self) -> dict[str, Any]:
        cfg: dict[str, Any] = {"op": self.spec.name, "args": self.op.get_config()}
        if self.in_map:
            cfg["in"] = dict(self.in_map)
        if self.out_map:
            cfg["out"] = dict(self.out_map)
        return cfg


class Pipeline(nn.Module):
    """A sequence of :class:`Step` over a sample dict ``{key: Tensor}``.

    Build from YAML with :meth:`from_config`. ``forward(sample)`` returns a dict holding the declared ``outputs``
    (``return_all=True`` keeps every intermediate key). ``last_timings`` holds seconds per step of the last call.

    Example:
        >>> pipe = Pipeline.from_config("merge_debevec")
        >>> [s.spec.name for s in pipe.steps]
        ['calibration.debevec', 'merge.debevec', 'tonemap.reinhard2002']
    """

    def __init__(
        self,
        steps: Iterable[Step],
        *,
        inputs: Iterable[str],
        outputs: Iterable[str],
        name: str | None = None,
        description: str | None = None,
    ) -> None:
        super().__init__()
        self.steps = nn.ModuleList(list(steps))
        self.inputs = list(inputs)
        self.outputs = list(outputs)
        self.name = name
        self.description = description
        self.last_timings: list[tuple[str, float]] = []
        self.check_flow()

    @classmethod
    def from_config(
        cls, config: str | pathlib.Path | dict[str, Any], overrides: Iterable[str] = ()
    ) -> "Pipeline":
        """Build from a YAML path, a shipped pipeline name or a dict; ``overrides`` are ``--set`` strings."""
        cfg = load_config(config, overrides)
        steps = [
            Step(s["op"], s.get("args"), in_map=s.get("in"), out_map=s.get("out"), index=i)
            for i, s in enumerate(cfg["steps"])
        ]
        return cls(steps, inputs=cfg["inputs"], outputs=cfg["outputs"], name=cfg.get("name"),
                   description=cfg.get("description"))

    def check_flow(self) -> None:
        """Check that every step's inputs are available when it runs and that the outputs are produced."""
        unknown = sorted(set(self.inputs) - set(ALL_KEYS))
        if unknown:
            raise ConfigError(f"pipeline inputs: unknown sample key(s) {', '.join(unknown)}; "
                              f"canonical keys: {', '.join(ALL_KEYS)}")
        available = list(self.inputs)
        for step in self.steps:
            missing = [k for k in step.reads() if k not in available]
            if missing:
                raise ConfigError(
                    f"{step.where} needs {', '.join(map(repr, missing))}; available: {', '.join(available)}"
                )
            for k in step.writes():
                if k not in available:
                    available.append(k)
        missing = [k for k in self.outputs if k not in available]
        if missing:
            raise ConfigError(
                f"pipeline outputs {', '.join(map(repr, missing))} are produced by no step; available: "
                f"{', '.join(available)}"
            )

    def forward(self, sample: Mapping[str, torch.Tensor], *, return_all: bool = False) -> dict[str, torch.Tensor]:
        missing = [k for k in self.inputs if k not in sample]
        if missing:
            raise ConfigError(f"pipeline input(s) {', '.join(map(repr, missing))} missing from the sample; "
                              f"got {', '.join(sample) or 'nothing'}")
        state = dict(sample)
        timings = []
        for step in self.steps:
            t0 = time.perf_counter()
            state = step(state)
            timings.append((step.spec.name, time.perf_counter() - t0))
        self.last_timings = timings
        if return_all:
            return state
        return {k: state[k] for k in self.outputs}

    def to_config(self) -> dict[str, Any]:
        """The config that rebuilds this pipeline (``Pipeline.from_config(p.to_config())`` is equivalent)."""
        cfg: dict[str, Any] = {"version": 1}
        if self.name:
            cfg["name"] = self.name
        if self.description:
            cfg["description"] = self.description
        cfg["inputs"] = list(self.inputs)
        cfg["steps"] = [s.to_config() for s in self.steps]
        cfg["outputs"] = list(self.outputs)
        return copy.deepcopy(cfg)

    def extra_repr(self) -> str:
        return f"inputs={self.inputs}, outputs={self.outputs}"
