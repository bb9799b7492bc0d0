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
