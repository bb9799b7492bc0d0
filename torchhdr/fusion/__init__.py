"""Exposure fusion (Mertens et al. 2007) and the image pyramids it blends with."""

from .mertens import (
    ARITHMETIC,
    GREY_WEIGHTS,
    FuseMertens,
    MertensWeights,
    fuse_mertens,
    mertens_weights,
    opencv_levels,
)
from .pyramids import (
    default_levels,
    gaussian_pyramid,
    laplacian_blend,
    laplacian_collapse,
    laplacian_pyramid,
    pyr_down,
    pyr_up,
)

__all__ = [
    "ARITHMETIC",
    "GREY_WEIGHTS",
    "FuseMertens",
    "MertensWeights",
    "default_levels",
    "fuse_mertens",
    "gaussian_pyramid",
    "laplacian_blend",
    "laplacian_collapse",
    "laplacian_pyramid",
    "mertens_weights",
    "opencv_levels",
    "pyr_down",
    "pyr_up",
]
