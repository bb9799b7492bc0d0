"""Robertson et al.'s maximum-likelihood radiance merge (seed 002 eq. 3.18-3.19)."""

from __future__ import annotations

import torch

from ..core.registry import HDROp, register_op
from ._engine import check_merge_args, merge

__all__ = ["MergeRobertson", "merge_robertson"]


def merge_robertson(
    images: torch.Tensor,
    exposure: torch.Tensor,
    response: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    weights: str = "robertson",
    weight_mode: str = "channel",
    clip_mode: str = "channel",
    noise: dict | None = None,
    iterations: int = 3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Merge an exposure stack into radiance with Robertson et al.'s ML estimate ``sum w t g(Z) / sum w t^2``.

    ``(B, N, C, H, W), (B, N), (B, C, L)[, (B, N, 1, H, W)] -> (B, C, H, W), (B, 1, H, W)``. Minimising the
    weighted squared error ``sum_n w_n (g(Z_n) - t_n E)^2`` (eq. 3.18) gives, per pixel and channel,

        ``E = sum_n w(Z_n) t_n g(Z_n) / sum_n w(Z_n) t_n^2``,

    i.e. eq. 3.14 with the weights ``w t^2`` of eq. 3.19. ``w`` is the certainty named by ``weights``: the default
    ``"robertson"`` is Robertson's Gaussian-like curve (:func:`~torchhdr.merge.weights.weights_robertson`, the
    table of OpenCV's ``MergeRobertson``), any value-based weighting can be used instead. Weightings that already are
    ML weights of ``g / t`` (``robertson`` itself, ``kirk_andersen``, ``granados``:
    :data:`~torchhdr.merge.weights.EXPOSURE_SCALED_WEIGHTS`) are not multiplied by ``t^2`` again, so for them this
    equals :func:`~torchhdr.merge.linear.merge_linear` with the same weights. With the defaults it reproduces
    ``cv2.MergeRobertson`` on every pixel that has an unclipped frame in every channel.

    Saturation safety as in :func:`~torchhdr.merge.debevec.merge_debevec`: a channel with no usable frame (all
    clipped, all black or all masked) takes ``g(Z) / t`` of the shortest exposure if that value is ``>= 0.5`` and of
    the longest otherwise, and ``valid`` is False there (OpenCV returns 0 there).

    Args:
        images: LDR stack ``(B, N, C, H, W)`` in [0, 1], or uint8 codes ``z = 255 x`` (8-bit frames as read:
            merged as the float32 frames ``z / 255``, to float32 rounding; the fast path looks them up in
            per-code tables, no float copy and no value pass).
        exposure: exposure times ``(B, N)`` in seconds, > 0.
        response: inverse response LUT ``(B, C, L)`` or ``(C, L)``, >= 0.
        mask: optional bool ``(B, N, 1, H, W)`` (broadcastable; 4-D ``(B, 1, H, W)`` applies to every frame).
        weights: certainty function (one of :data:`~torchhdr.merge.weights.MERGE_WEIGHTS`).
        weight_mode: ``"channel"`` (OpenCV), ``"mean"`` or ``"luminance"`` (shared weights).
        clip_mode: ``"channel"`` or ``"any"`` (see :func:`~torchhdr.merge.debevec.merge_debevec`).
        noise: sensor noise parameters for the noise-based weightings (see :mod:`torchhdr.merge.weights`).
        iterations: Granados re-evaluations (ignored otherwise).

    Returns:
        ``(radiance, valid)``: ``(B, C, H, W)`` (dtype of ``images``, float32 for codes) and ``(B, 1, H, W)`` bool.

    Raises:
        DTypeError, ShapeError, ExposureError, ValueRangeError, DeviceError: bad inputs (as the other merges).
        ConfigError: unknown ``weights`` / ``weight_mode`` / ``clip_mode``, bad ``noise`` or ``iterations``.

    References:
        M. A. Robertson, S. Borman, R. L. Stevenson, "Estimation-theoretic approach to dynamic range enhancement
        using multiple exposures", J. Electronic Imaging 12(2), 2003; seed 002 eq. 3.18-3.19.

    Example:
        >>> g = torch.linspace(0, 1, 256).expand(3, 256)
        >>> z = torch.stack([torch.full((3, 2, 2), 0.2), torch.full((3, 2, 2), 0.4)]).unsqueeze(0)
        >>> rad, valid = merge_robertson(z, torch.tensor([[1.0, 2.0]]), g)
        >>> rad[0, :, 0, 0], bool(valid.all())
        (tensor([0.2000, 0.2000, 0.2000]), True)
    """
    return merge(images, exposure, response, mask, weights=weights, weight_mode=weight_mode, clip_mode=clip_mode,
                 noise=noise, iterations=iterations, estimator="robertson")


@register_op(
    "merge.robertson",
    inputs=("images", "exposure", "response"),
    optional_inputs=("mask",),
    outputs=("radiance", "mask"),
    function=merge_robertson,
    differentiable=True,
    compilable=False,
    deterministic=True,
    codes=True,
)
class MergeRobertson(HDROp):
    """Robertson et al. ML radiance merge (module form of :func:`merge_robertson`).

    ``forward(images, exposure, response, mask=None) -> (radiance, valid)``; in a pipeline ``valid`` goes to the
    ``mask`` key.

    Example:
        >>> MergeRobertson().get_config()
        {'weights': 'robertson', 'weight_mode': 'channel', 'clip_mode': 'channel', 'noise': None, 'iterations': 3}
    """

    def __init__(self, *, weights: str = "robertson", weight_mode: str = "channel", clip_mode: str = "channel",
                 noise: dict | None = None, iterations: int = 3) -> None:
        super().__init__()
        check_merge_args(weights, weight_mode, clip_mode, noise, iterations)
        self.weights = weights
        self.weight_mode = weight_mode
        self.clip_mode = clip_mode
        self.noise = noise
        self.iterations = iterations
        self._store_config(weights=weights, weight_mode=weight_mode, clip_mode=clip_mode, noise=noise,
                           iterations=iterations)

    def forward(
        self, images: torch.Tensor, exposure: torch.Tensor, response: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return merge_robertson(images, exposure, response, mask, weights=self.weights, weight_mode=self.weight_mode,
                               clip_mode=self.clip_mode, noise=self.noise, iterations=self.iterations)
