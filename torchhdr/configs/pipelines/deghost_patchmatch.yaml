version: 1
name: deghost_patchmatch
description: >-
  Moving scenes (and hand-held shake), patch-based HDR reconstruction (Sen et al. 2012): Badki et al.'s
  motion-robust response calibration, then deghost.sen2012 synthesises every non-reference frame aligned with the
  middle one at its own exposure (PatchMatch search-and-vote from all frames re-exposed to it, coarse to fine) and
  merges them with the reference injected where it is well exposed; Reinhard 2002 tone mapping. The aligned stack
  replaces `images`: `torchhdr run deghost_patchmatch STACK --out DIR --save aligned` writes it. Defaults are the
  fast schedule (20 -> 1 iterations, PCA patch search, coherence votes only) with four measured additions to the
  paper: camera-shake pre-alignment (prealign: 8 px), the radiance kept within the reference's clipping bounds,
  Wexler-weighted votes and a search window of 3 coarsest-scale pixels on all scales (objects moving more than
  about 9% of the short side are not found: raise window). The authors' method is `--set steps.1.args.prealign=null
  --set steps.1.args.clip_bounds=false --set steps.1.args.vote=mean --set steps.1.args.window=8
  --set steps.1.args.window_scales=3`, their schedule and bidirectional vote `--set
  steps.1.args.iterations_coarse=50 --set steps.1.args.iterations_fine=5 --set steps.1.args.schedule=linear
  --set steps.1.args.completeness=0.3`.
inputs: [images, exposure]
steps:
  - op: calibration.badki
  - op: deghost.sen2012
    args: {patch_size: 7, scales: 10, min_size: 35}
  - op: tonemap.reinhard2002
    args: {key: 0.18}
outputs: [radiance, ldr]
