version: 1
name: fuse_mertens
description: >-
  Exposure fusion (Mertens, Kautz & Van Reeth 2007): contrast, saturation and well-exposedness weights
  (exponents 1, 1, 1, sigma 0.2), Laplacian-pyramid blending, result clipped to [0, 1]. No exposure times,
  no response curve, no radiance: the stack goes straight to a display image.
inputs: [images]
steps:
  - op: fusion.mertens
    args: {contrast: 1.0, saturation: 1.0, exposedness: 1.0, sigma: 0.2, clip: true}
outputs: [ldr]
