version: 1
name: merge_tocci
description: >-
  Blended winner-take-all (Tocci et al. 2011): each pixel from the longest exposure that is not clipped, blended
  into the next shorter one over the top fifth of its range (no banding); a frame with any clipped channel is
  skipped for the whole pixel. After Debevec & Malik calibration; Reinhard 2002 tone mapping.
inputs: [images, exposure]
steps:
  - op: calibration.debevec
    args: {samples: 300, sampling: grid, smoothness: 30.0}
  - op: merge.linear
    args: {weights: tocci, clip_mode: any}
  - op: tonemap.reinhard2002
    args: {key: 0.18}
outputs: [radiance, ldr]
