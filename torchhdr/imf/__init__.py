"""Intensity mapping functions between exposures: histogram specification (Grossberg & Nayar 2003), re-exposure."""

from .histogram import (
    IMFHistogram,
    apply_imf,
    imf_histogram,
    level_histograms,
    match_histograms,
)

from .reexpose import DIRECTIONS, Reexpose, reexpose, reexposure_valid

__all__ = [
    "IMFHistogram",
    "Reexpose",
    "DIRECTIONS",
    "apply_imf",
    "imf_histogram",
    "level_histograms",
    "match_histograms",
    "reexpose",
    "reexposure_valid",
]
