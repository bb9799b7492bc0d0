"""Re-exposure: map every frame of a stack to the reference exposure (or the reference to every frame's exposure).

Given a camera's inverse response ``g`` (pixel value -> relative sensor exposure) and exposure times ``t``, the value
the reference camera would have recorded at a pixel of frame ``n`` is ``Z'_n = g^{-1}(g(Z_n) t_ref / t_n)``, clipped
to [0, 1] (the reference camera saturates / bottoms out too). Without a response, the intensity mapping function
``tau_n`` (frame ``n`` -> reference, e.g. from :func:`~torchhdr.imf.histogram.imf_histogram`) does the same job
directly (Grossberg & Nayar 2003): ``Z'_n = tau_n(Z_n)``; the opposite direction uses its numerical inverse.

This is the building block of flow- and patch-based deghosting (Zimmer et al. 2011, Sen et al. 2012), which compare
frames only after bringing them to a common exposure.
"""

from __future__ import annotations

import torch

from ..calibration.response import apply_response, invert_response
from ..core.checks import (
    check_choice,
    check_exposure,
    check_frames,
    check_int,
    check_response,
    check_same_device,
    check_tensor,
    check_values,
)
from ..core.numerics import codes_to_float
from ..core.errors import ConfigError, DTypeError, ShapeError
from ..core.registry import HDROp, register_op
from .histogram import apply_imf

__all__ = ["DIRECTIONS", "Reexpose", "reexpose", "reexposure_valid"]

#: accepted values of ``direction``.
DIRECTIONS: tuple[str, ...] = ("to_reference", "from_reference")


def _resolve_reference(reference: object, frames: int) -> int:
    if reference is None:
        return frames // 2
    return check_int(reference, "reference", minimum=-frames, maximum=frames - 1) % frames


def _check_imf(imf: torch.Tensor, shape: tuple[int, ...]) -> None:
    check_tensor(imf, "imf")
    b, n, c = shape[:3]
    if imf.dim() != 4 or imf.shape[0] != b or imf.shape[1] != n or imf.shape[2] not in (1, c) or imf.shape[3] < 2:
        raise ShapeError(
            f"imf: expected (B, N, C, L) = ({b}, {n}, {c} or 1, L >= 2) to match images {tuple(shape)}, "
            f"got {tuple(imf.shape)}"
        )
    if not imf.is_floating_point():
        raise DTypeError(f"imf: expected a floating-point LUT, got dtype {imf.dtype}")
    check_values(imf, "imf", 0.0, 1.0)


def reexpose(
    images: torch.Tensor,
    exposure: torch.Tensor | None,
    response: torch.Tensor | None = None,
    imf: torch.Tensor | None = None,
    *,
    reference: int | None = None,
    direction: str = "to_reference",
) -> torch.Tensor:
    """Re-expose the frames of a stack to the reference exposure, or the reference to each frame's exposure.

    ``(B, N, C, H, W), (B, N)[, response (B, C, L) | imf (B, N, C, L)] -> (B, N, C, H, W)`` in [0, 1].

    With a ``response`` (inverse response LUT ``g``, see :mod:`torchhdr.calibration.response`):

    - ``direction="to_reference"``: ``out[:, n] = g^{-1}(g(Z_n) t_ref / t_n)``: what the reference exposure would
      have recorded at frame n's pixels (clipped to [0, 1]: saturation of the reference exposure is reproduced).
    - ``direction="from_reference"``: ``out[:, n] = g^{-1}(g(Z_ref) t_n / t_ref)``: the reference frame seen with
      frame n's exposure (e.g. to compare frame n with the reference in frame n's own exposure).

    With ``imf`` instead (LUT ``tau_n``: frame n -> reference, as returned by
    :func:`~torchhdr.imf.histogram.imf_histogram`; ``exposure`` is then not used and may be None):

    - ``to_reference``: ``out[:, n] = tau_n(Z_n)`` (:func:`~torchhdr.imf.histogram.apply_imf`).
    - ``from_reference``: ``out[:, n] = tau_n^{-1}(Z_ref)``, the piecewise-linear inverse of the monotone LUT
      (``searchsorted``, vectorised); reference values below ``tau_n(0)`` map to 0, above ``tau_n(1)`` to 1. On a
      flat stretch of ``tau_n`` (e.g. frame n saturated) the inverse is not unique and the top of the stretch is
      returned.

    The reference slot is returned unchanged (bit-exact copy of ``images[:, reference]``). Differentiable with
    respect to ``images`` (piecewise linear; zero gradient where the output clips). Information lost to clipping in
    the SOURCE frame cannot be recovered: use :func:`reexposure_valid` to mask those pixels.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``).
        exposure: exposure times ``(B, N)`` in seconds (only ratios matter); required with ``response``.
        response: inverse response LUT ``(B, C, L)`` or ``(C, L)`` (B and C may be 1), monotone increasing.
        imf: intensity mapping LUTs ``(B, N, C, L)`` (C may be 1) in [0, 1], frame n -> reference, non-decreasing.
            Exactly one of ``response`` / ``imf`` must be given.
        reference: index of the reference frame (negative counts from the end); ``None`` = middle frame ``N // 2``.
            With ``imf`` it must be the frame the IMFs map to.
        direction: ``"to_reference"`` or ``"from_reference"``.

    Returns:
        re-exposed stack ``(B, N, C, H, W)`` in [0, 1], dtype and device of ``images``.

    Raises:
        ConfigError: both or neither of ``response`` / ``imf`` given; bad ``reference`` or ``direction``.
        ShapeError / DTypeError / ValueRangeError: bad stack, response or IMF.
        ExposureError: missing or bad exposure times with ``response``.
        DeviceError: tensors on different devices.

    References:
        P. E. Debevec and J. Malik, "Recovering high dynamic range radiance maps from photographs", SIGGRAPH 1997
        (``g(Z) = ln E + ln t``; seed 002, eq. 3.8); M. D. Grossberg and S. K. Nayar, "Determining the camera
        response from images: What is knowable?", IEEE TPAMI 25(11), 2003 (intensity mapping functions; seed 001);
        H. Zimmer, A. Bruhn and J. Weickert, "Freehand HDR imaging of moving scenes with simultaneous resolution
        enhancement", Eurographics 2011 and P. Sen et al., "Robust patch-based HDR reconstruction of dynamic
        scenes", SIGGRAPH Asia 2012 (re-exposure before matching).

    Example:
        >>> g = torch.linspace(0, 1, 256).pow(2.2).expand(1, 3, 256)
        >>> z = torch.full((1, 3, 3, 2, 2), 0.5)
        >>> t = torch.tensor([[0.25, 1.0, 4.0]])
        >>> out = reexpose(z, t, g)
        >>> [round(v, 3) for v in out[0, :, 0, 0, 0].tolist()]
        [0.939, 0.5, 0.266]
    """
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    b, n, c, h, w = images.shape
    ref = _resolve_reference(reference, n)
    direction = check_choice(direction, "direction", DIRECTIONS)
    if (response is None) == (imf is None):
        got = "both" if response is not None else "neither"
        raise ConfigError(f"response, imf: expected exactly one of response (B, C, L) or imf (B, N, C, L), got {got}")
    is_ref = (torch.arange(n, device=images.device) == ref).reshape(1, n, 1, 1, 1)

    if response is not None:
        check_tensor(response, "response")
        lut = check_response(response, b, c)
        check_same_device("images", images, "response", response)
        exposure = check_exposure(exposure, b, n)
        check_same_device("images", images, "exposure", exposure)
        t = exposure.to(torch.float64)
        if direction == "to_reference":
            ratio = (t[:, ref : ref + 1] / t).to(images.dtype).reshape(b, n, 1, 1, 1)
            lin = apply_response(lut, images) * ratio
        else:
            ratio = (t / t[:, ref : ref + 1]).to(images.dtype).reshape(b, n, 1, 1, 1)
            lin = apply_response(lut, images[:, ref : ref + 1]) * ratio
        out = invert_response(lut, lin)
    else:
        _check_imf(imf, tuple(images.shape))
        check_same_device("images", images, "imf", imf)
        if exposure is not None:
            check_exposure(exposure, b, n)
        if direction == "to_reference":
            out = apply_imf(imf, images)
        else:
            src = images[:, ref : ref + 1].expand(b, n, c, h, w).reshape(b * n, c, h, w)
            lut = imf.to(images.dtype).reshape(b * n, imf.shape[2], imf.shape[3])
            out = invert_response(lut, src).reshape(b, n, c, h, w)
    return torch.where(is_ref, images, out.clamp(0.0, 1.0))


def reexposure_valid(
    images: torch.Tensor,
    *,
    reference: int | None = None,
    direction: str = "to_reference",
    low: float = 0.0,
    high: float = 1.0,
) -> torch.Tensor:
    """Mask of the pixels whose re-exposed value is trustworthy: the SOURCE value is clipped in no channel.

    ``(B, N, C, H, W) -> (B, N, 1, H, W)`` bool. A pixel of slot n is True when its source value lies strictly
    inside ``(low, high)`` in every channel; the source is frame n itself for ``direction="to_reference"`` and the
    reference frame for ``"from_reference"`` (then all slots share the reference's mask). With the defaults this is
    ``0 < Z < 1``: a value at 0 or 1 only bounds the scene radiance, so its re-exposed value may be wrong (e.g. a
    saturated long frame mapped to a short reference). Clipping of the OUTPUT is not marked invalid: it is the
    correct prediction of what the target exposure records. The reference slot of ``to_reference`` is marked like
    any other frame (its value is exact, but clipped there carries no radiance information either).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1] or uint8 codes (as ``z / 255``).
        reference: reference frame index; ``None`` = ``N // 2``.
        direction: ``"to_reference"`` or ``"from_reference"`` (as in :func:`reexpose`).
        low, high: open interval of unclipped values, ``0 <= low < high <= 1`` (e.g. ``1/255``, ``254/255`` for a
            safety margin of one 8-bit level).

    Returns:
        bool mask ``(B, N, 1, H, W)``, True = source unclipped.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack.
        ConfigError: bad ``reference``, ``direction``, ``low`` or ``high``.

    Example:
        >>> z = torch.tensor([0.0, 0.5, 1.0]).reshape(1, 3, 1, 1, 1)
        >>> reexposure_valid(z).flatten().tolist()
        [False, True, False]
        >>> reexposure_valid(z, direction="from_reference").flatten().tolist()
        [True, True, True]
    """
    check_frames(images)
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    n = images.shape[1]
    ref = _resolve_reference(reference, n)
    direction = check_choice(direction, "direction", DIRECTIONS)
    for name, v in (("low", low), ("high", high)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) <= 1.0:
            raise ConfigError(f"{name}: expected a number in [0, 1], got {v!r}")
    if not float(low) < float(high):
        raise ConfigError(f"low, high: expected low < high, got low={low!r}, high={high!r}")
    src = images if direction == "to_reference" else images[:, ref : ref + 1]
    ok = ((src > low) & (src < high)).all(dim=2, keepdim=True)
    return ok.expand(images.shape[0], n, 1, images.shape[3], images.shape[4])


@register_op(
    "imf.reexpose",
    inputs=("images", "exposure"),
    outputs=("reexposed",),
    function=reexpose,
    optional_inputs=("response", "imf"),
    differentiable=True,
    compilable=False,
    deterministic=True,
    codes=True,
)
class Reexpose(HDROp):
    """Re-expose every frame to the reference exposure (or the reference to each frame's) with a response or IMFs.

    ``(B, N, C, H, W), (B, N)[, response | imf] -> (B, N, C, H, W)``; see :func:`reexpose` for the arguments. In a
    pipeline it reads ``images``, ``exposure`` and whichever of ``response`` / ``imf`` the sample holds (exactly one)
    and writes ``reexposed``: the input stack is left as it is.

    Example:
        >>> g = torch.linspace(0, 1, 256).pow(2.2).expand(1, 3, 256)
        >>> op = Reexpose(reference=1)
        >>> op(torch.rand(1, 3, 3, 4, 4), torch.tensor([[0.25, 1.0, 4.0]]), response=g).shape
        torch.Size([1, 3, 3, 4, 4])
    """

    def __init__(self, *, reference: int | None = None, direction: str = "to_reference") -> None:
        super().__init__()
        if reference is not None:
            check_int(reference, "reference")
        check_choice(direction, "direction", DIRECTIONS)
        self._store_config(reference=reference, direction=direction)

    def forward(
        self,
        images: torch.Tensor,
        exposure: torch.Tensor | None,
        response: torch.Tensor | None = None,
        imf: torch.Tensor | None = None,
    ) -> torch.Tensor:
        return reexpose(images, exposure, response, imf, **self.get_config())
