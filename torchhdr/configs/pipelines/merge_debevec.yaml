version: 1
name: merge_debevec
description: >-
  Classic static-scene HDR: Debevec & Malik response calibration (300 grid samples, lambda 30: more
  robust to noise than OpenCV's 70 / 10, see tests/test_accuracy.py), log-domain Debevec merge,
  Reinhard 2002 global tone mapping to an sRGB display image.
inputs: [images, exposure]
steps:
  - op: calibration.debevec
    args: {samples: 300, sampling: grid, smoothness: 30.0}
  - op: merge.debevec
    args: {weights: hat}
  - op: tonemap.reinhard2002
    args: {key: 0.18}
outputs: [radiance, ldr]
