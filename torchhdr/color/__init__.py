"""Colour helpers: luminance, sRGB / gamma transfer curves, safe log of radiance."""

from .log import exp_radiance, log_radiance
from .luminance import LUMINANCE_WEIGHTS, luminance
from .transfer import gamma_decode, gamma_encode, linear_to_srgb, srgb_to_linear

__all__ = [
    "LUMINANCE_WEIGHTS",
    "exp_radiance",
    "gamma_decode",
    "gamma_encode",
    "linear_to_srgb",
    "log_radiance",
    "luminance",
    "srgb_to_linear",
]
