"""configs/pipelines/merge_debevec_aligned.yaml on a shaken synthetic stack: it runs and beats the unaligned one."""

from __future__ import annotations

import torch

from torchhdr.metrics import psnr_mu
from torchhdr.pipeline import Pipeline
from torchhdr.testing import synthetic_stack


def test_aligned_pipeline_beats_unaligned():
    shifts = torch.tensor([[[9, -6], [0, 0], [-7, 11]]])
    s = synthetic_stack(frames=3, height=96, width=128, stops=2.0, shifts=shifts, noise=(0.002, 0.001),
                        generator=21)
    sample = {"images": s.images, "exposure": s.exposure}
    aligned = Pipeline.from_config("merge_debevec_aligned")
    names = [st.spec.name for st in aligned.steps]
    assert names[:2] == ["align.mtb", "align.warp"] and "merge.debevec" in names
    out = aligned(sample, return_all=True)
    assert torch.equal(out["shifts"], shifts)
    assert out["radiance"].shape == (1, 3, 96, 128) and bool(torch.isfinite(out["radiance"]).all())
    plain = Pipeline.from_config("merge_debevec")(sample)
    p_al = float(psnr_mu(out["radiance"], s.radiance).mean())
    p_un = float(psnr_mu(plain["radiance"], s.radiance).mean())
    assert p_al > p_un + 5.0, (p_al, p_un)
    # merge.debevec's valid output: no seams where the shifted frames were filled
    assert bool(out["mask"].float().mean() > 0.95)
    # same result on the pipeline's other output
    assert out["ldr"].shape == (1, 3, 96, 128)


def test_fuse_mertens_aligned_pipeline_recovers_the_shifts_and_beats_unaligned_fusion():
    """configs/pipelines/fuse_mertens_aligned.yaml (no exposure times): MTB finds the true shifts, and the fusion of
    the warped frames (shifted-in pixels masked) is much closer to the fusion of the same scene shot without
    shake than fusing the shaken frames is (inside the frames' common region; the masked border still reaches the
    interior through the coarse pyramid levels, so the aligned result is not identical; masked pixels hold the
    mean of the valid frames, not the warp's black: measured 0.19x of the shaken error, 0.29x with black)."""
    from torchhdr.fusion import fuse_mertens

    shifts = torch.tensor([[[9, -6], [0, 0], [-7, 11]]])
    kw = {"frames": 3, "height": 96, "width": 128, "stops": 2.0, "noise": (0.002, 0.001), "generator": 21}
    s, still = synthetic_stack(shifts=shifts, **kw), synthetic_stack(**kw)
    assert torch.equal(s.radiance, still.radiance)
    pipe = Pipeline.from_config("fuse_mertens_aligned")
    assert pipe.inputs == ["images"] and [st.spec.name for st in pipe.steps] == ["align.mtb", "align.warp",
                                                                                 "fusion.mertens"]
    out = pipe({"images": s.images}, return_all=True)
    assert torch.equal(out["shifts"], shifts)
    ldr = out["ldr"]
    assert ldr.shape == (1, 3, 96, 128) and bool(((ldr >= 0) & (ldr <= 1)).all())
    ref = fuse_mertens(still.images)
    inner = (slice(None), slice(None), slice(12, -12), slice(12, -12))
    err_aligned = float((ldr - ref)[inner].abs().mean())
    err_shaken = float((fuse_mertens(s.images) - ref)[inner].abs().mean())
    assert err_aligned < 0.25 * err_shaken, (err_aligned, err_shaken)
    cropped = Pipeline.from_config("fuse_mertens_aligned", ["steps.1.args.crop=true"])({"images": s.images})
    assert cropped["ldr"].shape == (1, 3, 96 - 6 - 11, 128 - 9 - 7)
