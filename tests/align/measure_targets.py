"""Measure the MTB alignment targets of issue 4 (not a test; run: python tests/align/measure_targets.py [trials]).

Synthetic shaken stacks (torchhdr.testing.synthetic_stack), integer shifts uniform in [-32, 32] for every
non-reference frame, exposures 1 or 2 stops apart, N = 3 and 5, 8-bit, light noise. Prints the fraction of frames
whose shift is recovered exactly, for the robust default, the opencv preset (same algorithm as cv2.AlignMTB) and
align.row_column.
"""

from __future__ import annotations

import sys
import time

import torch

from torchhdr.align import align_mtb, align_row_column
from torchhdr.testing import synthetic_stack


def run(trials: int = 30) -> None:
    torch.set_num_threads(1)
    for h, w in ((384, 512), (120, 160)):
        for n in (3, 5):
            stats = {"robust": [0, 0], "opencv": [0, 0], "row_column": [0, 0]}
            t_rob = 0.0
            for t in range(trials):
                g = torch.Generator().manual_seed(1000 + t)
                sh = torch.randint(-32, 33, (1, n, 2), generator=g)
                sh[:, n // 2] = 0
                s = synthetic_stack(height=h, width=w, frames=n, stops=1.0 + (t % 2), shifts=sh,
                                    noise=(0.002, 0.001), generator=t + 17 * n)
                others = [i for i in range(n) if i != n // 2]
                t0 = time.perf_counter()
                est = {"robust": align_mtb(s.images)}
                t_rob += time.perf_counter() - t0
                est["opencv"] = align_mtb(s.images, method="opencv", pairs="reference")
                est["row_column"] = align_row_column(s.images)
                for k, v in est.items():
                    ok = (v[:, others] == s.shifts[:, others]).all(dim=-1)
                    stats[k][0] += int(ok.sum())
                    stats[k][1] += ok.numel()
            line = ", ".join(f"{k} {a}/{b} = {100 * a / b:.1f}%" for k, (a, b) in stats.items())
            print(f"{w}x{h} N={n}: exact frames: {line}; robust {1000 * t_rob / trials:.1f} ms/stack")


if __name__ == "__main__":
    run(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
