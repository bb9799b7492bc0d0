version: 1
name: deghost_flow
description: >-
  Hand-held brackets of a moving scene, flow-based deghosting (Kang et al. 2003 HDR stitching with Zimmer et al.
  2011 exposure-invariant flow): median threshold bitmap alignment of the camera shake (a small search range: on
  frames that are largely saturated or dominated by moving objects MTB can lock onto the wrong motion, and the
  flow then has to undo it), integer-shift warp with valid masks, Badki et al.'s motion-robust response
  calibration, gradient-constancy flow of every frame to the middle one (its brightness term re-exposes by
  histogram specification), the consistency-weighted merge that warps every frame by its flow and rejects pixels
  the re-exposed reference contradicts (in the reference's clipped regions, the best-exposed consistent frame),
  Reinhard 2002 tone mapping. `torchhdr run deghost_flow STACK --out DIR --save flow` also writes the flows.
inputs: [images, exposure]
steps:
  - op: align.mtb
    args: {max_shift: 16}
  - op: align.warp
    args: {transform: shifts}
  - op: calibration.badki
  - op: flow.gradient_constancy
    args: {warps: 5, fixed_point_iterations: 3, sor_iterations: 10, gamma: 0.5}
  - op: merge.flow
    args: {weights: hat, sigma_max: 0.0627, fill: best}
  - op: tonemap.reinhard2002
    args: {key: 0.18}
outputs: [radiance, ldr]
