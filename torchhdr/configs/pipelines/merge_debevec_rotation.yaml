version: 1
name: merge_debevec_rotation
description: >-
  Hand-held brackets with camera roll: median threshold bitmap search over translations and small rotations
  (Ward 2003 with the rotation extension of Grosch 2006 / Jacobs et al. 2008; up to 4 degrees), a bilinear
  homography warp with the valid mask of every frame, then the merge_debevec recipe (Debevec & Malik
  calibration, log-domain merge that ignores the pixels rotated in from outside the frames, Reinhard 2002).
inputs: [images, exposure]
steps:
  - op: align.mtb_rotation
    args: {max_angle: 4.0, max_shift: 48}
  - op: align.warp
    args: {transform: homography}
  - op: calibration.debevec
    args: {samples: 300, sampling: grid, smoothness: 30.0}
  - op: merge.debevec
    args: {weights: hat}
  - op: tonemap.reinhard2002
    args: {key: 0.18}
outputs: [radiance, ldr]
