"""flow.consistency: forward-backward round-trip masks in the frames' own grids."""

from __future__ import annotations

import pytest
import torch

from torchhdr.core.errors import ConfigError, ShapeError
from torchhdr.flow import FlowConsistency, flow_consistency, flow_to_reference
from torchhdr.testing import synthetic_stack

FAST = {"warps": 2, "sor_iterations": 4}


def test_identical_frames_are_consistent_everywhere(device):
    s = synthetic_stack(height=24, width=32, stops=0.0001, generator=0, device=device)
    flow = torch.zeros(1, 3, 2, 24, 32, device=device)
    m = flow_consistency(s.images, flow, **FAST)
    assert m.shape == (1, 3, 1, 24, 24 + 8) and m.dtype == torch.bool and bool(m.all())


def test_a_wrong_forward_flow_is_flagged_and_the_true_one_passes():
    """Frames shifted by known integers: with the true constant flows the interior is consistent; a forward flow
    that is wrong by 4 px in a block fails there (the reverse flow does not undo it)."""
    shifts = torch.tensor([[[3, -2], [0, 0], [-2, 3]]])
    s = synthetic_stack(height=48, width=64, shifts=shifts, generator=1, dtype=torch.float64)
    flow = torch.zeros(1, 3, 2, 48, 64, dtype=torch.float64)
    flow[0, :, 0] = -shifts[0, :, 0, None, None].double()
    flow[0, :, 1] = -shifts[0, :, 1, None, None].double()
    good = flow_consistency(s.images, flow, warps=3, sor_iterations=8)
    inner = good[0, :, 0, 8:-8, 8:-8]
    assert float(inner.double().mean()) > 0.97
    bad_flow = flow.clone()
    bad_flow[0, 0, 0, 16:32, 20:40] += 4.0
    bad = flow_consistency(s.images, bad_flow, warps=3, sor_iterations=8)
    # frame-0 pixels q whose round trip lands in the corrupted block: q + w_b(q) = q + (3, -2) in it
    hit = bad[0, 0, 0, 18 + 2:34 - 2, 17 + 2:37 - 2]
    assert float(hit.double().mean()) < 0.2
    assert bool(bad[0, 1].all())  # the reference is never flagged


def test_batched_equals_per_stack_and_module_equals_function():
    s = synthetic_stack(batch=2, height=24, width=32, moving_objects=1, generator=2)
    flow = flow_to_reference(s.images, **FAST)
    m = flow_consistency(s.images, flow, **FAST)
    for b in range(2):
        assert torch.equal(m[b:b + 1], flow_consistency(s.images[b:b + 1], flow[b:b + 1], **FAST))
    assert torch.equal(FlowConsistency(**FAST)(s.images, flow), m)


def test_bad_input_raises_typed_errors():
    s = synthetic_stack(height=16, width=16, generator=0)
    with pytest.raises(ShapeError, match="flow"):
        flow_consistency(s.images, torch.zeros(1, 2, 2, 16, 16))
    with pytest.raises(ConfigError, match="alpha2"):
        FlowConsistency(alpha2=-1.0)
    with pytest.raises(ConfigError, match="warps"):
        flow_consistency(s.images, torch.zeros(1, 3, 2, 16, 16), warps=0)
