"""Whole deghosting reconstructions of dynamic scenes: patch-based HDR synthesis (Sen et al. 2012)."""

from .sen2012 import *  # noqa: F401,F403
from .sen2012 import __all__  # noqa: F401
