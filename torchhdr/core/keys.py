"""Canonical sample keys passed between pipeline steps (see DESIGN.md section 4).

Ops are tensor-in / tensor-out; only the pipeline layer knows these keys.
"""

from __future__ import annotations

IMAGES = "images"  #: (B, N, C, H, W) LDR stack in [0, 1]
EXPOSURE = "exposure"  #: (B, N) exposure times in seconds
RESPONSE = "response"  #: (B, C, L) inverse camera response LUT g: [0, 1] -> linear
IMF = "imf"  #: (B, N, C, L) intensity mapping LUTs of each frame to the reference
REEXPOSED = "reexposed"  #: (B, N, C, H, W) frames mapped to the reference exposure (or the reference to theirs)
SHIFTS = "shifts"  #: (B, N, 2) integer (dx, dy) shifts
HOMOGRAPHY = "homography"  #: (B, N, 3, 3)
FLOW = "flow"  #: (B, N, 2, H, W) backward flow
NNF = "nnf"  #: (B, 2, H, W) offsets
WEIGHTS = "weights"  #: (B, N, 1 or C, H, W)
MASK = "mask"  #: (B, N, 1, H, W) or (B, 1, H, W) bool, True = valid
RADIANCE = "radiance"  #: (B, C, H, W) scene-linear radiance
LDR = "ldr"  #: (B, C, H, W) display image in [0, 1]

ALL_KEYS: tuple[str, ...] = (
    IMAGES,
    EXPOSURE,
    RESPONSE,
    IMF,
    REEXPOSED,
    SHIFTS,
    HOMOGRAPHY,
    FLOW,
    NNF,
    WEIGHTS,
    MASK,
    RADIANCE,
    LDR,
)
