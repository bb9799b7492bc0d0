version: 1
name: fuse_mertens_aligned
description: >-
  Hand-held brackets, no exposure times needed: robust median threshold bitmap alignment (Ward 2003; neighbour
  pairs, exhaustive coarse search), integer-shift warp without resampling plus the valid mask of every frame, then
  exposure fusion (Mertens, Kautz & Van Reeth 2007; exponents 1, 1, 1, sigma 0.2, clipped to [0, 1]) that gives
  zero weight to the pixels shifted in from outside the frames and never reads them (the border is fused from
  the frames that cover it; --set steps.1.args.crop=true crops to the region every frame covers instead).
inputs: [images]
steps:
  - op: align.mtb
    args: {max_shift: 48}
  - op: align.warp
    args: {transform: shifts}
  - op: fusion.mertens
    args: {contrast: 1.0, saturation: 1.0, exposedness: 1.0, sigma: 0.2, clip: true}
outputs: [ldr]
