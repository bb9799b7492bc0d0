"""Pipelines: the op registry, ``Step`` / ``Pipeline`` modules and YAML configs."""

from .config import apply_overrides, dump_config, load_config, resolve_config_path, shipped_configs
from .pipeline import Pipeline, Step
from .registry import build_op, describe_op, get_op, list_ops

__all__ = [
    "Pipeline",
    "Step",
    "build_op",
    "describe_op",
    "get_op",
    "list_ops",
    "load_config",
    "apply_overrides",
    "dump_config",
    "resolve_config_path",
    "shipped_configs",
]
