"""Intensity mapping functions between exposures: histogram specification (Grossberg & Nayar 2003)."""

from .histogram import (
    IMFHistogram,
    apply_imf,
    imf_histogram,
    level_histograms,
    match_histograms,
)

__all__ = ["IMFHistogram", "apply_imf", "imf_histogram", "level_histograms", "match_histograms"]
