version: 1
name: merge_robertson
description: >-
  Robertson et al. 2003 maximum-likelihood merge (sum w t g(Z) / sum w t^2 with Robertson's Gaussian-like
  certainty, the same estimate as cv2.MergeRobertson) after Debevec & Malik calibration; Reinhard 2002 global
  tone mapping.
inputs: [images, exposure]
steps:
  - op: calibration.debevec
    args: {samples: 300, sampling: grid, smoothness: 30.0}
  - op: merge.robertson
    args: {weights: robertson}
  - op: tonemap.reinhard2002
    args: {key: 0.18}
outputs: [radiance, ldr]
