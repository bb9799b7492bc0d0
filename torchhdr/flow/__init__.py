"""Exposure-invariant variational optical flow (Zimmer et al. 2011) and flow helpers.

``flow.gradient_constancy`` (:class:`FlowGradientConstancy` / :func:`flow_to_reference`) computes backward flows of
every frame to the reference, ``(B, N, C, H, W) -> (B, N, 2, H, W)``; :func:`flow_gradient_constancy` does one pair.
Helpers: :func:`warp_flow` (re-exported from :mod:`torchhdr.align.warp`), :func:`forward_backward_consistency`,
:func:`flow_to_color`, :func:`endpoint_error` (per pixel) and :func:`flow_epe` (mean, from :mod:`torchhdr.metrics`);
the solver's optional discrete steps (:mod:`torchhdr.flow.candidates`): :func:`census_descriptor`,
:func:`match_cost`, :func:`select_flow_candidates`, :func:`fill_unmatched`.
"""

from ..align.warp import warp_flow
from ..metrics import flow_epe
from .candidates import (
    census_descriptor,
    fill_unmatched,
    match_cost,
    select_flow_candidates,
)
from .consistency import FlowConsistency, flow_consistency
from .utils import (
    color_wheel,
    endpoint_error,
    flow_to_color,
    forward_backward_consistency,
)
from .zimmer import (
    FlowGradientConstancy,
    flow_gradient_constancy,
    flow_pyramid_sizes,
    flow_to_reference,
)

__all__ = [
    "FlowConsistency",
    "FlowGradientConstancy",
    "census_descriptor",
    "color_wheel",
    "endpoint_error",
    "fill_unmatched",
    "flow_consistency",
    "flow_epe",
    "flow_gradient_constancy",
    "flow_pyramid_sizes",
    "flow_to_color",
    "flow_to_reference",
    "forward_backward_consistency",
    "match_cost",
    "select_flow_candidates",
    "warp_flow",
]
