version: 1
name: merge_debevec_aligned
description: >-
  Hand-held brackets: robust median threshold bitmap alignment (Ward 2003; neighbour pairs, exhaustive coarse
  search), integer-shift warp without resampling plus the valid mask of every frame, then the merge_debevec
  recipe (Debevec & Malik calibration, log-domain merge that ignores the pixels shifted in from outside the
  frames, Reinhard 2002 tone mapping).
inputs: [images, exposure]
steps:
  - op: align.mtb
    args: {max_shift: 48}
  - op: align.warp
    args: {transform: shifts}
  - op: calibration.debevec
    args: {samples: 300, sampling: grid, smoothness: 30.0}
  - op: merge.debevec
    args: {weights: hat}
  - op: tonemap.reinhard2002
    args: {key: 0.18}
outputs: [radiance, ldr]
