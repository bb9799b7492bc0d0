"""Intensity mapping functions between exposures: histogram specification (Grossberg & Nayar 2003), re-exposure."""

from .histogram import (
    IMFHistogram,
    apply_imf,
    imf_histogram,
    level_histograms,
    match_histograms,
)

from .reexpose import DIRECTIONS, Reexpose, reexpose, reexposure_valid
from .robust import (
    IMFRobust,
    histogram_modes,
    imf_robust,
    joint_histograms,
    monotone_hermite,
    ransac_monotone_spline,
)

__all__ = [
    "IMFHistogram",
    "IMFRobust",
    "histogram_modes",
    "imf_robust",
    "joint_histograms",
    "monotone_hermite",
    "ransac_monotone_spline",
    "Reexpose",
    "DIRECTIONS",
    "apply_imf",
    "imf_histogram",
    "level_histograms",
    "match_histograms",
    "reexpose",
    "reexposure_valid",
]
