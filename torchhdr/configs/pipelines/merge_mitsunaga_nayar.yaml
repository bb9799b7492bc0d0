version: 1
name: merge_mitsunaga_nayar
description: >-
  Mitsunaga & Nayar 1999 signal-to-noise weights g(Z) / g'(Z) (seed 002 eq. 3.17) on the response recovered by
  Debevec & Malik calibration; linear-domain average; Reinhard 2002 tone mapping.
inputs: [images, exposure]
steps:
  - op: calibration.debevec
    args: {samples: 300, sampling: grid, smoothness: 30.0}
  - op: merge.linear
    args: {weights: mitsunaga_nayar, clip_mode: any}
  - op: tonemap.reinhard2002
    args: {key: 0.18}
outputs: [radiance, ldr]
