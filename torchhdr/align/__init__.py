"""Global alignment of exposure stacks: median threshold bitmaps (Ward 2003), row/column histograms (Guthier et
al.), and warps (integer shifts, homographies, dense flow) with valid-pixel masks."""

from .mtb import (
    MTB_METHODS,
    MTB_PAIRS,
    AlignMTB,
    align_mtb,
    mtb_bitmaps,
    mtb_grey,
    mtb_shift,
)
from .row_column import AlignRowColumn, align_row_column, row_column_histograms
from .warp import (
    WARP_TRANSFORMS,
    Warp,
    apply_shifts,
    common_valid_region,
    crop_to_valid,
    warp,
    warp_flow,
    warp_homography,
    warp_shifts,
)

__all__ = [
    "MTB_METHODS",
    "MTB_PAIRS",
    "WARP_TRANSFORMS",
    "AlignMTB",
    "AlignRowColumn",
    "Warp",
    "align_mtb",
    "align_row_column",
    "apply_shifts",
    "common_valid_region",
    "crop_to_valid",
    "mtb_bitmaps",
    "mtb_grey",
    "mtb_shift",
    "row_column_histograms",
    "warp",
    "warp_flow",
    "warp_homography",
    "warp_shifts",
]
