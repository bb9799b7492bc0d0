"""Synthetic stacks with ground truth and assert helpers, public for users' own torch unit tests.

Example:
    >>> from torchhdr.testing import synthetic_stack
    >>> s = synthetic_stack(height=16, width=16)
    >>> s.images.shape
    torch.Size([1, 3, 3, 16, 16])
"""

from __future__ import annotations

from .asserts import assert_radiance_close, assert_response_close
from .responses import (
    CameraResponse,
    ChannelResponses,
    GammaResponse,
    PolynomialResponse,
    SampledResponse,
    SigmoidResponse,
    as_channel_responses,
    response_dorf,
    response_from_samples,
    response_gamma,
    response_polynomial,
    response_sigmoid,
)
from .synthetic import WELL_EXPOSED, SyntheticStack, shift_frames, synthetic_stack, well_exposed

__all__ = [
    "synthetic_stack",
    "SyntheticStack",
    "shift_frames",
    "well_exposed",
    "WELL_EXPOSED",
    "assert_radiance_close",
    "assert_response_close",
    "CameraResponse",
    "ChannelResponses",
    "GammaResponse",
    "SigmoidResponse",
    "PolynomialResponse",
    "SampledResponse",
    "as_channel_responses",
    "response_gamma",
    "response_sigmoid",
    "response_polynomial",
    "response_from_samples",
    "response_dorf",
]
