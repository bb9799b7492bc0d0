version: 1
name: merge_debevec_homography
description: >-
  Hand-held brackets with rotation and zoom: homography alignment from learning-free features on
  exposure-normalised frames (Tomaszewska & Mantiuk 2007: IMF normalisation, Harris corners, upright SIFT
  descriptors, mutual ratio-test matches, RANSAC; frames whose fit is poor fall back to the MTB translation),
  bilinear homography warp plus the valid mask of every frame, then the merge_debevec recipe (Debevec & Malik
  calibration, whose hat weights ignore the zero-filled borders; log-domain merge that ignores the pixels outside
  the warped frames; Reinhard 2002 tone mapping).
inputs: [images, exposure]
steps:
  - op: align.homography
    args: {max_features: 1000, pairs: neighbour, fallback: mtb}
  - op: align.warp
    args: {transform: homography}
  - op: calibration.debevec
    args: {samples: 300, sampling: grid, smoothness: 30.0}
  - op: merge.debevec
    args: {weights: hat}
  - op: tonemap.reinhard2002
    args: {key: 0.18}
outputs: [radiance, ldr]
