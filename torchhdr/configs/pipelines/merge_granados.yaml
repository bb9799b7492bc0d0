version: 1
name: merge_granados
description: >-
  Noise-optimal merge (Granados et al. 2010, seed 004 eq. 1): each frame weighted by the inverse variance of its
  radiance estimate under a Poisson-Gaussian sensor model, re-evaluated at the current estimate. The noise
  parameters are in the units of the calibrated response g(Z) (Debevec calibration: g(mid-grey) = 1) and are
  camera-specific: measure them with a photon transfer curve and set them, e.g.
  --set steps.1.args.noise.gain=0.002 --set steps.1.args.noise.read=0.01. The values below are a placeholder
  (about 2,500 electrons full well and 5 electrons read noise for a gamma-2.2 camera, g(1) ~ 4.6).
inputs: [images, exposure]
steps:
  - op: calibration.debevec
    args: {samples: 300, sampling: grid, smoothness: 30.0}
  - op: merge.linear
    args: {weights: granados, noise: {gain: 0.002, read: 0.01}, clip_mode: any}
  - op: tonemap.reinhard2002
    args: {key: 0.18}
outputs: [radiance, ldr]
