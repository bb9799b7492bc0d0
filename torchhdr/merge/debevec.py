"""Debevec & Malik's radiance merge: weighted average of log exposures (seed 002, eq. 3.14 in the log domain)."""

from __future__ import annotations

import torch

from ..core.registry import HDROp, register_op
from ._engine import check_merge_args, merge

__all__ = ["MergeDebevec", "merge_debevec"]


def merge_debevec(
    images: torch.Tensor,
    exposure: torch.Tensor,
    response: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    weights: str = "hat",
    weight_mode: str = "channel",
    clip_mode: str = "channel",
    noise: dict | None = None,
    iterations: int = 3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Merge an exposure stack into radiance with Debevec & Malik's log-domain weighted average.

    ``(B, N, C, H, W), (B, N), (B, C, L)[, (B, N, 1, H, W)] -> (B, C, H, W), (B, 1, H, W)``. Per pixel and channel,

        ``ln E = sum_n w(Z_n) (ln g(Z_n) - ln t_n) / sum_n w(Z_n)``,

    with ``g`` the inverse response (linearly interpolated between its ``L`` levels, then logged) and ``t_n`` the
    exposure times. ``weights="opencv", weight_mode="mean"`` reproduces ``cv2.MergeDebevec`` (OpenCV 5.x) on every
    pixel that has at least one unclipped frame in every channel.

    Saturation safety: a channel with no informative frame (weight above the clip floor: ``0 < Z < 1`` for the hat,
    8-bit levels 1..254 for ``"opencv"``; masked-out frames never count) is not estimated: it takes ``g(Z) / t`` of
    the shortest exposure if that frame's value is ``>= 0.5`` (saturated side) and of the longest exposure
    otherwise (black side), and ``valid`` is False there. With ``weight_mode="mean"`` the weights are shared across
    channels (as OpenCV does) but this test is still made per channel, so a channel clipped in every frame falls
    back even when the other channels are well exposed. Shared weights with ``clip_mode="channel"`` average a
    channel's clipped values into its estimate (OpenCV's hue shift where one channel clips); ``clip_mode="any"``
    drops such frames for the whole pixel. Outputs are finite and >= 0.

    Args:
        images: LDR stack ``(B, N, C, H, W)`` in [0, 1] (float16/bfloat16 inputs are accumulated in float32),
            or uint8 codes ``z = 255 x`` (8-bit frames as read: merged as the float32
            frames ``z / 255``, to float32 rounding; the fast path looks them up in per-code tables, no float
            copy and no value pass).
        exposure: exposure times ``(B, N)`` in seconds, > 0.
        response: inverse camera response LUT ``(B, C, L)`` or ``(C, L)`` (B and C may be 1), >= 0, on the levels
            ``z_i = i / (L - 1)``.
        mask: optional bool ``(B, N, 1, H, W)`` (or ``(B, N, C, H, W)``, anything broadcastable; a 4-D
            ``(B, 1, H, W)`` mask applies to every frame) valid-pixel masks; False gives the frame weight 0 there.
            A tensor, so positional-or-keyword (not a module argument).
        weights: a weighting of :data:`~torchhdr.merge.weights.MERGE_WEIGHTS`: ``"hat"`` (Debevec & Malik,
            eq. 3.15), ``"opencv"`` (:func:`~torchhdr.merge.weights.weights_opencv`), ``"gaussian"``,
            ``"broad_hat"``, ``"mann_picard"``, ``"mitsunaga_nayar"``, ``"robertson"``, ``"tsin"``,
            ``"kirk_andersen"``, ``"granados"`` (needs ``noise``), ``"madden"``, ``"tocci"`` (definitions in
            :mod:`torchhdr.merge.weights`).
        weight_mode: ``"channel"`` (each channel weighted by its own value), ``"mean"`` (the channel mean of the
            weights, shared by all channels, as OpenCV's ``MergeDebevec``) or ``"luminance"`` (the weighting
            evaluated on the luminance of the frame, shared: no colour casts).
        clip_mode: ``"channel"`` (each channel drops its own clipped values) or ``"any"`` (a frame with any clipped
            channel at a pixel is dropped for all its channels there, when another frame is unclipped in all
            channels: no hue shift where one channel clips).
        noise: sensor noise parameters ``{gain, read[, dark, dark_frame, pixel_gain]}`` in the units of the
            response (see :mod:`torchhdr.merge.weights`), used by ``tsin``, ``kirk_andersen``, ``granados``; a
            ``pixel_gain`` (flat field) divides the result.
        iterations: re-evaluations of the Granados weights at the current estimate (ignored by other weightings).

    Returns:
        ``(radiance, valid)``: radiance ``(B, C, H, W)`` (dtype of ``images``, float32 for codes; in units of
        ``g / t``) and ``valid`` ``(B, 1, H, W)`` bool, False where any channel took the fallback.

    Raises:
        DTypeError: ``images`` neither float nor uint8, non-float ``response``, or a non-bool ``mask``.
        ShapeError: ``images`` not 5-D, ``response`` not ``(B, C, L)``-compatible, ``mask`` not broadcastable.
        ExposureError: ``exposure`` missing, not ``(B, N)``, non-finite or not > 0.
        ValueRangeError: NaN/Inf or out-of-[0, 1] ``images``, non-finite or negative ``response``.
        ConfigError: unknown ``weights`` / ``weight_mode`` / ``clip_mode``, bad ``noise`` (or none for
            ``granados``), ``iterations`` not an int >= 0.
        DeviceError: inputs on different devices.

    References:
        P. E. Debevec and J. Malik, "Recovering High Dynamic Range Radiance Maps from Photographs", SIGGRAPH 1997,
        eq. 6; O. Gallo and P. Sen, "Stack-Based Algorithms for HDR Capture and Reconstruction" (seed 002),
        eq. 3.14-3.15.

    Example:
        >>> g = torch.linspace(0, 1, 256).expand(3, 256)
        >>> z = torch.stack([torch.full((3, 2, 2), 0.2), torch.full((3, 2, 2), 0.4)]).unsqueeze(0)
        >>> rad, valid = merge_debevec(z, torch.tensor([[1.0, 2.0]]), g)
        >>> rad[0, :, 0, 0], bool(valid.all())
        (tensor([0.2000, 0.2000, 0.2000]), True)
    """
    return merge(images, exposure, response, mask, weights=weights, weight_mode=weight_mode, clip_mode=clip_mode,
                 noise=noise, iterations=iterations, estimator="log")


@register_op(
    "merge.debevec",
    inputs=("images", "exposure", "response"),
    optional_inputs=("mask",),
    outputs=("radiance", "mask"),
    function=merge_debevec,
    differentiable=True,
    compilable=False,
    deterministic=True,
    codes=True,
)
class MergeDebevec(HDROp):
    """Debevec & Malik log-domain radiance merge (module form of :func:`merge_debevec`).

    ``forward(images, exposure, response, mask=None) -> (radiance, valid)``; in a pipeline the ``valid`` output is
    written to the ``mask`` key.

    Example:
        >>> op = MergeDebevec(weights="opencv", weight_mode="mean")
        >>> op.get_config()
        {'weights': 'opencv', 'weight_mode': 'mean', 'clip_mode': 'channel', 'noise': None, 'iterations': 3}
    """

    def __init__(self, *, weights: str = "hat", weight_mode: str = "channel", clip_mode: str = "channel",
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
        return merge_debevec(images, exposure, response, mask, weights=self.weights, weight_mode=self.weight_mode,
                             clip_mode=self.clip_mode, noise=self.noise, iterations=self.iterations)
