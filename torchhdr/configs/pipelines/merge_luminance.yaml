version: 1
name: merge_luminance
description: >-
  Colour-cast-free merge: the broad hat of Ward's Photosphere / Akyuz evaluated on the luminance of each frame
  and shared by all channels, and a frame dropped for every channel of a pixel where any channel clips (as long
  as another frame is unclipped there), so a saturated colour keeps its hue. Linear-domain average after Debevec &
  Malik calibration; Reinhard 2002 tone mapping.
inputs: [images, exposure]
steps:
  - op: calibration.debevec
    args: {samples: 300, sampling: grid, smoothness: 30.0}
  - op: merge.linear
    args: {weights: broad_hat, weight_mode: luminance, clip_mode: any}
  - op: tonemap.reinhard2002
    args: {key: 0.18}
outputs: [radiance, ldr]
