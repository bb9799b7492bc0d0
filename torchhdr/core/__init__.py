"""Core: errors, input checks, canonical keys, numerics and the op registry. Imports nothing else from torchhdr."""

from . import checks, errors, keys, numerics
from .errors import *  # noqa: F401,F403
from .registry import HDROp, OpSpec, register_op

__all__ = ["checks", "errors", "keys", "numerics", "HDROp", "OpSpec", "register_op", *errors.__all__]
