"""Synthetic exposure stacks with ground truth (radiance, response, shifts, motion masks).

:func:`synthetic_stack` renders a seeded procedural HDR scene (or a given radiance map) through a known camera
response into an LDR exposure stack, optionally with Poisson-Gaussian noise, quantisation, integer camera shifts
and moving objects, and returns every ground-truth quantity a test needs in a :class:`SyntheticStack`.

Everything is vectorised over batch, frames and pixels; the scene is a continuous function of pixel coordinates, so
shifted frames show exactly the same scene content as unshifted ones (no border resampling).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ..core.checks import check_exposure, check_image, check_int, check_positive
from ..core.errors import ConfigError, DTypeError, ShapeError
from .responses import ChannelResponses, as_channel_responses

__all__ = ["SyntheticStack", "synthetic_stack", "shift_frames", "well_exposed", "WELL_EXPOSED"]

#: pixel-value range counted as "well exposed" by :func:`well_exposed` and used to choose the exposure scale.
WELL_EXPOSED: tuple[float, float] = (0.05, 0.95)
#: stops kept inside the union of the frames' well-exposed windows at each end of the procedural scene's range.
_MARGIN_STOPS = 0.25


@dataclass
class SyntheticStack:
    """Synthetic exposure stack and its ground truth (see :func:`synthetic_stack` for the image model).

    Attributes:
        images: ``(B, N, C, H, W)`` LDR frames in [0, 1] (unless ``clip=False``).
        exposure: ``(B, N)`` exposure times (relative units; the longest default frame is 1).
        radiance: ``(B, C, H, W)`` scene-linear ground truth of the reference frame's view (moving objects at their
            reference-frame positions).
        inverse_response: ``(B, C, L)`` true inverse response LUT ``g``, ``g(1) = 1``.
        forward_response: per-channel forward response ``f`` (``.forward(x)``, ``.inverse(z)``, ``.inverse_lut()``).
        shifts: ``(B, N, 2)`` long ``(dx, dy)``: translating frame n by it realigns it with the reference.
        masks: ``(B, N, 1, H, W)`` bool, True where frame n is static / consistent with the reference.
        reference: index of the reference frame.
        scale: ``(B,)`` factor of the image model: sensor exposure ``X = scale * exposure * radiance``.
        bits: quantisation bits (None = none).
        noise: ``(shot, read)`` noise parameters or None.
    """

    images: torch.Tensor
    exposure: torch.Tensor
    radiance: torch.Tensor
    inverse_response: torch.Tensor
    forward_response: ChannelResponses
    shifts: torch.Tensor
    masks: torch.Tensor
    reference: int
    scale: torch.Tensor
    bits: int | None = None
    noise: tuple[float, float] | None = None

    def as_sample(self) -> dict[str, torch.Tensor]:
        """The stack as a pipeline sample with canonical keys (images, exposure, response, shifts, mask, radiance)."""
        return {
            "images": self.images,
            "exposure": self.exposure,
            "response": self.inverse_response,
            "shifts": self.shifts,
            "mask": self.masks,
            "radiance": self.radiance,
        }


def _make_generator(generator: torch.Generator | int | None) -> torch.Generator:
    if generator is None:
        return torch.Generator().manual_seed(0)
    if isinstance(generator, int) and not isinstance(generator, bool):
        return torch.Generator().manual_seed(generator)
    if isinstance(generator, torch.Generator):
        return generator
    raise ConfigError(f"generator: expected a torch.Generator, an int seed or None, got {type(generator).__name__}")


def _rand(g: torch.Generator, *shape: int) -> torch.Tensor:
    return torch.rand(shape, generator=g, device=g.device, dtype=torch.float64)


def _window_stops(responses: ChannelResponses) -> tuple[float, float]:
    """log2 of the sensor exposures whose pixel values are WELL_EXPOSED, intersected over channels."""
    z = torch.tensor(WELL_EXPOSED, dtype=torch.float64)
    lows, highs = [], []
    for r in responses.responses:
        x = r.inverse(z)
        lows.append(math.log2(max(float(x[0]), 1e-300)))
        highs.append(math.log2(max(float(x[1]), 1e-300)))
    return max(lows), min(highs)


def _scene_u(params: dict, xs: torch.Tensor, ys: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Procedural static scene in normalised log units u in [0, 1].

    ``xs, ys``: ``(B, M, H, W)`` scene coordinates in pixels (float64). Returns ``(B, M, C, H, W)``.
    """
    size = float(min(height, width))
    xn, yn = xs / width - 0.5, ys / height - 0.5  # ~[-0.5, 0.5] over the reference view

    def p(name: str) -> torch.Tensor:  # (B, K) -> (B, 1, K, 1, 1) broadcastable against (B, M, K, H, W)
        return params[name][:, None, :, None, None]

    x5, y5 = xs[:, :, None], ys[:, :, None]  # (B, M, 1, H, W)
    xn5, yn5 = xn[:, :, None], yn[:, :, None]

    # 1. smooth gradient across the view in a random direction, in [-1, 1] over the reference view
    th = params["grad_theta"][:, None, :, None, None]  # (B, 1, 1, 1, 1)
    c, s = torch.cos(th), torch.sin(th)
    proj = (c * xn5 + s * yn5) / (0.5 * (c.abs() + s.abs()))
    base = 0.3 * proj  # (B, M, 1, H, W)

    # 2. log-normal blobs (Gaussian bumps in log radiance), coloured per channel
    d2 = ((x5 - p("blob_x") * width) ** 2 + (y5 - p("blob_y") * height) ** 2) / (p("blob_sigma") * size) ** 2
    bumps = torch.exp(-0.5 * d2)  # (B, M, K, H, W)
    # colours: (B, K, C) -> weighted sum over K gives (B, M, C, H, W)
    u = base + torch.einsum("bmkhw,bkc->bmchw", bumps, params["blob_amp"])

    # 3. panels with sharp edges (rectangles shifting log radiance)
    in_panel = (
        ((x5 - p("panel_x") * width).abs() <= p("panel_w") * size)
        & ((y5 - p("panel_y") * height).abs() <= p("panel_h") * size)
    ).to(torch.float64)
    u = u + torch.einsum("bmkhw,bk->bmhw", in_panel, params["panel_amp"])[:, :, None]

    # 4. fine texture: sum of oriented sinusoids (periods of a few pixels)
    ph = (x5 * torch.cos(p("tex_theta")) + y5 * torch.sin(p("tex_theta"))) * (2 * math.pi / p("tex_period"))
    tex = torch.sin(ph + p("tex_phase")).sum(dim=2, keepdim=True) * 0.025
    u = u + tex

    # soft compression into (0.12, 0.88): no flat clamped areas
    u = 0.5 + 0.38 * torch.tanh((u - 0.0) / 0.45)

    # 5. a dark shadow region (soft-edged rectangle) pulling u towards the bottom of the range
    def soft_box(cx, cy, hw, hh):
        sx = torch.sigmoid((hw * size - (x5 - cx * width).abs()) / 2.0)
        sy = torch.sigmoid((hh * size - (y5 - cy * height).abs()) / 2.0)
        return sx * sy

    shadow = soft_box(p("shadow_x"), p("shadow_y"), p("shadow_w"), p("shadow_h"))[:, :, 0:1]
    u = u * (1.0 - 0.88 * shadow)

    # 6. a bright light source: a disc at the top of the range with a glow around it
    r_light = p("light_r")[:, :, 0:1] * size
    dl = torch.sqrt((x5 - p("light_x")[:, :, 0:1] * width) ** 2 + (y5 - p("light_y")[:, :, 0:1] * height) ** 2)
    glow = 0.95 * torch.exp(-0.5 * ((dl - r_light).clamp_min(0) / (1.5 * r_light)) ** 2)
    u = torch.maximum(u, glow)
    u = torch.where(dl <= r_light, torch.ones_like(u), u)
    return u.clamp(0.0, 1.0)


def _scene_params(g: torch.Generator, batch: int, channels: int) -> dict[str, torch.Tensor]:
    kb, kp, kt = 6, 4, 8
    prm: dict[str, torch.Tensor] = {}
    prm["grad_theta"] = _rand(g, batch, 1) * 2 * math.pi
    prm["blob_x"] = _rand(g, batch, kb)
    prm["blob_y"] = _rand(g, batch, kb)
    prm["blob_sigma"] = 0.08 + 0.17 * _rand(g, batch, kb)
    amp = (_rand(g, batch, kb, 1) * 2 - 1) * 0.35
    prm["blob_amp"] = amp + (_rand(g, batch, kb, channels) * 2 - 1) * 0.08  # per-channel colour
    prm["panel_x"] = _rand(g, batch, kp)
    prm["panel_y"] = _rand(g, batch, kp)
    prm["panel_w"] = 0.05 + 0.15 * _rand(g, batch, kp)
    prm["panel_h"] = 0.05 + 0.15 * _rand(g, batch, kp)
    prm["panel_amp"] = (_rand(g, batch, kp) * 2 - 1) * 0.2
    prm["tex_theta"] = _rand(g, batch, kt) * math.pi
    prm["tex_period"] = 3.0 + 21.0 * _rand(g, batch, kt)
    prm["tex_phase"] = _rand(g, batch, kt) * 2 * math.pi
    prm["shadow_x"] = 0.2 + 0.6 * _rand(g, batch, 1)
    prm["shadow_y"] = 0.2 + 0.6 * _rand(g, batch, 1)
    prm["shadow_w"] = 0.12 + 0.1 * _rand(g, batch, 1)
    prm["shadow_h"] = 0.12 + 0.1 * _rand(g, batch, 1)
    prm["light_x"] = 0.15 + 0.7 * _rand(g, batch, 1)
    prm["light_y"] = 0.15 + 0.7 * _rand(g, batch, 1)
    prm["light_r"] = 0.03 + 0.03 * _rand(g, batch, 1)
    return prm


def _object_params(g: torch.Generator, batch: int, count: int, channels: int,
                   size_scale: float = 1.0) -> dict[str, torch.Tensor]:
    prm: dict[str, torch.Tensor] = {}
    prm["disc"] = _rand(g, batch, count) < 0.5
    prm["cx"] = 0.2 + 0.6 * _rand(g, batch, count)
    prm["cy"] = 0.2 + 0.6 * _rand(g, batch, count)
    prm["half"] = (0.08 + 0.07 * _rand(g, batch, count)) * size_scale
    prm["aspect"] = 0.6 + 0.8 * _rand(g, batch, count)
    ang = _rand(g, batch, count) * 2 * math.pi
    speed = 0.05 + 0.04 * _rand(g, batch, count)  # fraction of min(H, W) per frame
    prm["vx"], prm["vy"] = speed * torch.cos(ang), speed * torch.sin(ang)
    prm["level"] = 0.3 + 0.4 * _rand(g, batch, count)
    prm["colour"] = (_rand(g, batch, count, channels) * 2 - 1) * 0.08
    prm["stripe_theta"] = _rand(g, batch, count) * math.pi
    prm["stripe_period"] = 4.0 + 8.0 * _rand(g, batch, count)
    return prm


def _objects(prm: dict, xs: torch.Tensor, ys: torch.Tensor, steps: torch.Tensor, height: int, width: int):
    """Moving objects. ``steps``: (M,) frame offsets from the reference. Returns occupancy (B, M, K, H, W) and
    object u values (B, M, K, C, H, W)."""
    size = float(min(height, width))

    def p(name):  # (B, K) -> (B, 1, K, 1, 1)
        return prm[name][:, None, :, None, None]

    st = steps.to(xs)[None, :, None, None, None]
    cx = p("cx") * width + p("vx") * size * st
    cy = p("cy") * height + p("vy") * size * st
    lx, ly = xs[:, :, None] - cx, ys[:, :, None] - cy  # object-local coordinates (B, M, K, H, W)
    hw, hh = p("half") * size, p("half") * size * p("aspect")
    rect = (lx.abs() <= hw) & (ly.abs() <= hh)
    disc = (lx / hw) ** 2 + (ly / hh) ** 2 <= 1.0
    occ = torch.where(p("disc"), disc, rect)
    th = p("stripe_theta")
    stripes = torch.sin((lx * torch.cos(th) + ly * torch.sin(th)) * (2 * math.pi / p("stripe_period")))
    u = p("level") + 0.12 * torch.tanh(3.0 * stripes)  # (B, M, K, H, W)
    u = u[:, :, :, None] + prm["colour"][:, None, :, :, None, None]  # (B, M, K, C, H, W)
    return occ, u.clamp(0.0, 1.0)


def _as_exposure(exposures, batch: int, frames: int | None, stops: float) -> torch.Tensor:
    if exposures is None:
        n = 3 if frames is None else frames
        t = 2.0 ** (stops * (torch.arange(n, dtype=torch.float64) - (n - 1)))
        return t.expand(batch, n).clone()
    if isinstance(exposures, torch.Tensor):
        t = exposures.detach().to("cpu", torch.float64)
    else:
        try:
            t = torch.tensor([float(v) for v in exposures], dtype=torch.float64)
        except (TypeError, ValueError):
            raise ConfigError(f"exposures: expected a list of numbers or a (B, N) tensor, got {exposures!r}") from None
    if t.dim() == 1:
        t = t.expand(batch, t.numel()).clone()
    if t.dim() != 2 or t.shape[0] != batch:
        raise ShapeError(f"exposures: expected (N,) or (B, N) with B = {batch}, got {tuple(t.shape)}")
    if frames is not None and t.shape[1] != frames:
        raise ConfigError(f"exposures: expected {frames} values (frames={frames}), got {t.shape[1]}")
    return check_exposure(t, batch, t.shape[1], "exposures")


def _extended_forward(responses: ChannelResponses, x: torch.Tensor) -> torch.Tensor:
    """f on [0, 1] continued linearly (with the end slope) above 1: used when ``clip=False``."""
    inside = responses.forward(x.clamp(0.0, 1.0))
    d = 1e-4
    one = torch.ones((1, responses.channels, 1, 1), dtype=x.dtype, device=x.device)
    slope = (responses.forward(one) - responses.forward(one - d)) / d  # (1, C, 1, 1)
    return torch.where(x > 1, 1.0 + (x - 1.0) * slope, inside)


def synthetic_stack(
    *,
    batch: int = 1,
    frames: int | None = None,
    height: int = 64,
    width: int = 96,
    channels: int = 3,
    exposures: Sequence[float] | torch.Tensor | None = None,
    stops: float = 2.0,
    radiance: torch.Tensor | None = None,
    response: object = "gamma",
    noise: tuple[float, float] | None = None,
    bits: int | None = 8,
    clip: bool = True,
    shifts: torch.Tensor | Sequence | None = None,
    moving_objects: int = 0,
    object_scale: float = 1.0,
    reference: int | None = None,
    levels: int = 256,
    scale: float | None = None,
    generator: torch.Generator | int | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> SyntheticStack:
    """Render a synthetic exposure stack with full ground truth.

    ``-> SyntheticStack`` with images ``(B, N, C, H, W)``, exposure ``(B, N)``, radiance ``(B, C, H, W)``,
    inverse_response ``(B, C, L)``, shifts ``(B, N, 2)``, masks ``(B, N, 1, H, W)``.

    Image model (computed in float64, cast to ``dtype`` at the end), per batch item b, frame n, channel c, pixel p::

        R_n(p)  = scene radiance seen by frame n: static scene at p + shifts[b, n], moving objects at their
                  frame-n positions (R_ref = radiance, the returned ground truth)
        X       = scale[b] * exposure[b, n] * R_n(p)                    sensor exposure, saturation at 1
        X'      = X + sqrt(shot^2 * X + read^2) * e,  e ~ N(0, 1)       if noise = (shot, read), else X' = X
        E       = clamp(X', 0, 1)                                       if clip, else clamp_min(X', 0)
        Z       = f_c(E)                                                forward response of channel c
        images  = round(Z * (2^bits - 1)) / (2^bits - 1)                if bits, else Z

    With ``clip=False`` the response is continued linearly above 1 with its end slope, so images may exceed 1.
    The true inverse response is ``g_c = f_c^{-1}``, returned as an ``L = levels`` LUT normalised to ``g(1) = 1``;
    hence ``g(images) / (scale * exposure)`` recovers ``R_n`` wherever a pixel is neither clipped nor quantised
    away.

    Default exposures: ``exposure[n] = 2^(stops * (n - (N - 1)))``: frames ordered short to long, ``stops`` apart,
    the longest is 1. The default reference frame is the middle one, ``N // 2``.

    Procedural scene (``radiance=None``): a smooth gradient, coloured log-normal blobs, sharp-edged panels, a fine
    sinusoidal texture, a dark soft-edged shadow and a bright disc light source with a glow, built in normalised
    log units ``u`` in [0, 1] per channel and mapped to ``radiance = 2^(lo + u (hi - lo))`` with ``scale = 1``.
    ``lo`` / ``hi`` are chosen from the response and the exposures: ``[lo, hi]`` is the union of the frames'
    well-exposed windows (pixel values in :data:`WELL_EXPOSED` = [0.05, 0.95] in every channel) shrunk by a quarter
    stop at each end. So with the defaults every pixel is well exposed in at least one frame, the longest frame
    saturates the light source and the shortest frame is under-exposed in the shadow. The scene is a continuous
    function of pixel coordinates, so shifted frames contain no resampling or border artefacts.
    For a given ``radiance`` the default ``scale`` (per image) maps its maximum to ``2^hi``.

    Shifts convention (DESIGN.md section 2): ``shifts[b, n] = (dx, dy)`` is the integer translation that, applied to
    frame n, realigns it with the reference: ``frame_n(x, y) = reference_view(x + dx, y + dy)``, so translating
    frame n by ``(dx, dy)`` (``out(x, y) = frame_n(x - dx, y - dy)``, see :func:`shift_frames`) gives the reference
    view wherever ``(x - dx, y - dy)`` lies inside the frame. I.e. frame n's content is moved by ``-shift``.
    ``shifts[:, reference]`` must be 0.

    Masks: in frame n's own pixel grid, False where a moving object covers the scene point seen by that pixel in
    frame n or in the reference frame, True elsewhere (the reference frame's mask is False on its own objects).
    Static pixels shifted in from outside the reference view stay True (they are static, merely out of view).

    Args:
        batch: B >= 1.
        frames: N >= 1 (3 by default, or the number of ``exposures``).
        height, width: H, W >= 1.
        channels: C >= 1.
        exposures: None (default spacing), a list of N numbers or an ``(N,)`` / ``(B, N)`` tensor of positive times.
        stops: spacing of the default exposures in stops (> 0).
        radiance: None (procedural) or a ``(B, C, H, W)`` non-negative finite tensor (the reference view; with
            ``shifts`` it is shifted with zero padding outside, and ``moving_objects`` must be 0).
        response: ``"gamma"`` (2.2), ``"sigmoid"``, ``"linear"``, a response from :mod:`torchhdr.testing.responses`,
            or a list of C of them (one per channel).
        noise: None or ``(shot, read)`` >= 0: noise std ``sqrt(shot^2 X + read^2)`` in sensor units (saturation 1).
        bits: quantisation bits (8 or 16 typical, 1..24) or None.
        clip: clip the noisy sensor signal at saturation (1). See the model above.
        shifts: None (all zero) or ``(B, N, 2)`` / ``(N, 2)`` integers ``(dx, dy)``; see the convention above.
        moving_objects: number of moving textured rectangles / discs (>= 0).
        object_scale: size factor of the moving objects (> 0; 1 = default sizes, half-widths 8-15% of
            ``min(H, W)``); it scales only their size (same random draws, positions and motion), so e.g. 2 gives
            objects covering about four times the area, for protocols that need large motion.
        reference: reference frame index (default ``N // 2``; negative counts from the end).
        levels: L of the returned inverse-response LUT (>= 2).
        scale: the model's scale factor (> 0); None = automatic as described.
        generator: a ``torch.Generator`` or an int seed; None uses seed 0 (deterministic). Random numbers are drawn
            on the generator's device (then moved), so a seed gives the same stack on every device up to float
            rounding; the rendering itself runs on ``device`` in float64.
        dtype: floating dtype of the returned tensors.
        device: device of the returned tensors.

    Returns:
        :class:`SyntheticStack`.

    Raises:
        ConfigError: a bad argument (sizes, bits, noise, response, shift of the reference frame, ...).
        ShapeError: ``radiance`` / ``shifts`` / ``exposures`` of the wrong shape.
        ExposureError: non-positive or non-finite exposures.
        DTypeError: ``dtype`` not floating, ``shifts`` not integer.

    References:
        P. E. Debevec and J. Malik, SIGGRAPH 1997 (seed 002): ``Z = f(E t)``, ``g = ln f^{-1}``.
        S. W. Hasinoff, F. Durand, W. T. Freeman, "Noise-optimal capture for high dynamic range photography",
        CVPR 2010: Poisson-Gaussian (shot + read) sensor noise.

    Example:
        >>> s = synthetic_stack(batch=2, frames=3, height=16, width=24, generator=torch.Generator().manual_seed(1))
        >>> s.images.shape, s.exposure.shape, s.radiance.shape, s.inverse_response.shape
        (torch.Size([2, 3, 3, 16, 24]), torch.Size([2, 3]), torch.Size([2, 3, 16, 24]), torch.Size([2, 3, 256]))
        >>> s.exposure[0].tolist()
        [0.0625, 0.25, 1.0]
    """
    batch = check_int(batch, "batch", minimum=1)
    if frames is not None:
        frames = check_int(frames, "frames", minimum=1)
    height = check_int(height, "height", minimum=1)
    width = check_int(width, "width", minimum=1)
    channels = check_int(channels, "channels", minimum=1)
    stops = check_positive(stops, "stops")
    moving_objects = check_int(moving_objects, "moving_objects", minimum=0)
    object_scale = check_positive(object_scale, "object_scale")
    levels = check_int(levels, "levels", minimum=2)
    if bits is not None:
        bits = check_int(bits, "bits", minimum=1, maximum=24)
    if not isinstance(clip, bool):
        raise ConfigError(f"clip: expected a bool, got {clip!r}")
    if scale is not None:
        scale = check_positive(scale, "scale")
    if noise is not None:
        if not isinstance(noise, (tuple, list)) or len(noise) != 2:
            raise ConfigError(f"noise: expected None or a pair (shot, read) of numbers >= 0, got {noise!r}")
        noise = (check_positive(noise[0], "noise[0] (shot)", allow_zero=True),
                 check_positive(noise[1], "noise[1] (read)", allow_zero=True))
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise DTypeError(f"dtype: expected a floating torch.dtype, got {dtype!r}")
    device = torch.device(device) if device is not None else torch.device("cpu")
    g = _make_generator(generator)
    f = as_channel_responses(response, channels)

    t = _as_exposure(exposures, batch, frames, stops)  # (B, N) float64 cpu
    n_frames = t.shape[1]
    if reference is None:
        reference = n_frames // 2
    reference = check_int(reference, "reference", minimum=-n_frames, maximum=n_frames - 1) % n_frames

    if shifts is None:
        sh = torch.zeros(batch, n_frames, 2, dtype=torch.long)
    else:
        sh = shifts if isinstance(shifts, torch.Tensor) else torch.tensor(shifts)
        if sh.is_floating_point() or sh.is_complex() or sh.dtype == torch.bool:
            raise DTypeError(f"shifts: expected an integer tensor of (dx, dy) pixels, got dtype {sh.dtype}")
        sh = sh.detach().to("cpu", torch.long)
        if sh.dim() == 2:
            sh = sh.expand(batch, *sh.shape)
        if tuple(sh.shape) != (batch, n_frames, 2):
            raise ShapeError(f"shifts: expected (B, N, 2) = ({batch}, {n_frames}, 2) or (N, 2), got {tuple(sh.shape)}")
        if bool((sh[:, reference] != 0).any()):
            raise ConfigError(
                f"shifts: expected zero shift for the reference frame {reference}, got {sh[:, reference].tolist()}"
            )
        sh = sh.clone()

    # log2 range of the scene: union of the frames' well-exposed windows, shrunk by a margin
    a, b_ = _window_stops(f)
    lo = a - torch.log2(t.max(dim=1).values) + _MARGIN_STOPS  # (B,)
    hi = b_ - torch.log2(t.min(dim=1).values) - _MARGIN_STOPS
    if bool((hi <= lo).any()):
        raise ConfigError(
            "exposures/response: the frames' well-exposed windows leave no usable range "
            f"(log2 range [{lo.tolist()}, {hi.tolist()}]); use more widely spaced exposures"
        )

    # pixel coordinates of every frame in scene coordinates: (B, N, H, W)
    cdev = device  # compute on the target device; random numbers are drawn on the generator's device
    jj = torch.arange(width, dtype=torch.float64, device=cdev)
    ii = torch.arange(height, dtype=torch.float64, device=cdev)
    sh_f = sh.to(cdev, torch.float64)
    xs = jj[None, None, None, :] + sh_f[:, :, 0, None, None]
    ys = ii[None, None, :, None] + sh_f[:, :, 1, None, None]
    xs, ys = torch.broadcast_tensors(xs, ys)
    xs, ys = xs.contiguous(), ys.contiguous()
    ref_x = jj[None, None, None, :].expand(batch, 1, height, width)
    ref_y = ii[None, None, :, None].expand(batch, 1, height, width)
    steps = torch.arange(n_frames, dtype=torch.float64, device=cdev) - reference

    if radiance is None:
        prm = {k: v.to(cdev) for k, v in _scene_params(g, batch, channels).items()}
        u_ref = _scene_u(prm, ref_x, ref_y, height, width)[:, 0]  # (B, C, H, W)
        if bool((sh == 0).all()):  # every frame sees the reference view
            u_frames = u_ref[:, None].expand(batch, n_frames, channels, height, width)
        else:
            u_frames = _scene_u(prm, xs, ys, height, width)  # (B, N, C, H, W)
        masks = torch.ones(batch, n_frames, 1, height, width, dtype=torch.bool, device=cdev)
        if moving_objects:
            oprm = {k: v.to(cdev) for k, v in _object_params(g, batch, moving_objects, channels,
                                                                           object_scale).items()}
            occ, u_obj = _objects(oprm, xs, ys, steps, height, width)  # frame positions, frame coords
            # reference-frame object positions seen at each frame's scene coordinates (for the masks)
            occ_refpos, _ = _objects(oprm, xs, ys, torch.zeros_like(steps), height, width)
            for k in range(moving_objects):  # paint objects in order (later on top)
                u_frames = torch.where(occ[:, :, k, None], u_obj[:, :, k], u_frames)
            masks = ~(occ.any(dim=2) | occ_refpos.any(dim=2))[:, :, None]
            occ_r, u_obj_r = _objects(oprm, ref_x, ref_y, torch.zeros_like(steps[:1]), height, width)
            for k in range(moving_objects):
                u_ref = torch.where(occ_r[:, 0, k, None], u_obj_r[:, 0, k], u_ref)
        lo_d, hi_d = lo.to(cdev)[:, None, None, None], hi.to(cdev)[:, None, None, None]
        rad_ref = torch.exp2(lo_d + u_ref * (hi_d - lo_d))
        rad_frames = torch.exp2(lo_d[:, None] + u_frames * (hi_d - lo_d)[:, None])
        scale_t = torch.full((batch,), 1.0 if scale is None else scale, dtype=torch.float64)
    else:
        if moving_objects:
            raise ConfigError("moving_objects: expected 0 when a radiance map is given (objects are procedural)")
        check_image(radiance, "radiance")
        if tuple(radiance.shape) != (batch, channels, height, width):
            raise ShapeError(
                f"radiance: expected (B, C, H, W) = ({batch}, {channels}, {height}, {width}), "
                f"got {tuple(radiance.shape)}"
            )
        rad_ref = radiance.detach().to(cdev, torch.float64)
        xi, yi = xs.long(), ys.long()
        inside = (xi >= 0) & (xi < width) & (yi >= 0) & (yi < height)  # (B, N, H, W)
        flat = (yi.clamp(0, height - 1) * width + xi.clamp(0, width - 1)).reshape(batch, 1, -1)
        src = rad_ref.reshape(batch, channels, -1)
        gathered = torch.gather(src, 2, flat.expand(batch, channels, -1).contiguous())
        rad_frames = gathered.reshape(batch, channels, n_frames, height, width).permute(0, 2, 1, 3, 4)
        rad_frames = rad_frames * inside[:, :, None]
        masks = torch.ones(batch, n_frames, 1, height, width, dtype=torch.bool, device=cdev)
        if scale is None:
            peak = rad_ref.reshape(batch, -1).max(dim=1).values
            peak = peak.cpu()
            scale_t = torch.where(peak > 0, torch.exp2(hi) / peak.clamp_min(1e-300), torch.ones_like(peak))
        else:
            scale_t = torch.full((batch,), scale, dtype=torch.float64)

    x = scale_t.to(cdev)[:, None, None, None, None] * t.to(cdev)[:, :, None, None, None] * rad_frames
    if noise is not None and (noise[0] > 0 or noise[1] > 0):
        e = torch.randn(x.shape, generator=g, device=g.device, dtype=torch.float64).to(cdev)
        x = x + torch.sqrt(noise[0] ** 2 * x + noise[1] ** 2) * e
    x = x.clamp(0.0, 1.0) if clip else x.clamp_min(0.0)
    z = f.forward(x) if clip else _extended_forward(f, x)
    if bits is not None:
        q = float(2**bits - 1)
        z = torch.round(z * q) / q

    lut = f.inverse_lut(levels, dtype=torch.float64).to(device=device, dtype=dtype)
    return SyntheticStack(
        images=z.to(device=device, dtype=dtype),
        exposure=t.to(device=device, dtype=dtype),
        radiance=rad_ref.to(device=device, dtype=dtype),
        inverse_response=lut.expand(batch, channels, levels).clone(),
        forward_response=f,
        shifts=sh.to(device),
        masks=masks.to(device),
        reference=reference,
        scale=scale_t.to(device=device, dtype=dtype),
        bits=bits,
        noise=None if noise is None else tuple(noise),
    )


def shift_frames(images: torch.Tensor, shifts: torch.Tensor, *, fill: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Translate each frame by its integer shift: ``out[b, n](x, y) = images[b, n](x - dx, y - dy)``.

    ``(B, N, C, H, W), (B, N, 2) -> (B, N, C, H, W), (B, N, 1, H, W) bool``. With the :class:`SyntheticStack`
    convention, ``shift_frames(s.images, s.shifts)`` realigns every frame with the reference; the mask is True where
    the source pixel lies inside the frame (``fill`` elsewhere).

    Args:
        images: ``(B, N, C, H, W)`` tensor (any dtype).
        shifts: ``(B, N, 2)`` integer ``(dx, dy)``.
        fill: value outside the source frame.

    Returns:
        (shifted images, valid mask).

    Raises:
        ShapeError: wrong shapes. DTypeError: non-integer shifts.

    Example:
        >>> im = torch.arange(4.0).reshape(1, 1, 1, 1, 4)
        >>> shift_frames(im, torch.tensor([[[1, 0]]]))[0].flatten().tolist()
        [0.0, 0.0, 1.0, 2.0]
    """
    if not isinstance(images, torch.Tensor) or images.dim() != 5:
        raise ShapeError(f"images: expected a (B, N, C, H, W) tensor, got "
                         f"{tuple(images.shape) if isinstance(images, torch.Tensor) else type(images).__name__}")
    b, n, c, h, w = images.shape
    if not isinstance(shifts, torch.Tensor) or tuple(shifts.shape) != (b, n, 2):
        raise ShapeError(f"shifts: expected (B, N, 2) = ({b}, {n}, 2), got "
                         f"{tuple(shifts.shape) if isinstance(shifts, torch.Tensor) else type(shifts).__name__}")
    if shifts.is_floating_point() or shifts.dtype == torch.bool:
        raise DTypeError(f"shifts: expected an integer tensor, got dtype {shifts.dtype}")
    sh = shifts.to(images.device, torch.long)
    xs = torch.arange(w, device=images.device)[None, None, None, :] - sh[:, :, 0, None, None]
    ys = torch.arange(h, device=images.device)[None, None, :, None] - sh[:, :, 1, None, None]
    xs, ys = torch.broadcast_tensors(xs, ys)
    valid = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    flat = (ys.clamp(0, h - 1) * w + xs.clamp(0, w - 1)).reshape(b, n, 1, h * w).expand(b, n, c, h * w)
    out = torch.gather(images.reshape(b, n, c, h * w), 3, flat).reshape(b, n, c, h, w)
    out = torch.where(valid[:, :, None], out, torch.full_like(out, fill))
    return out, valid[:, :, None]


def well_exposed(images: torch.Tensor, *, low: float = WELL_EXPOSED[0], high: float = WELL_EXPOSED[1]) -> torch.Tensor:
    """Pixels whose values lie in ``[low, high]`` in every channel.

    ``(B, N, C, H, W) -> (B, N, 1, H, W)`` bool (or ``(B, C, H, W) -> (B, 1, H, W)``).

    Example:
        >>> well_exposed(torch.tensor([0.0, 0.5, 1.0]).reshape(1, 1, 1, 1, 3)).flatten().tolist()
        [False, True, False]
    """
    if not isinstance(images, torch.Tensor) or images.dim() not in (4, 5):
        raise ShapeError("images: expected a (B, N, C, H, W) or (B, C, H, W) tensor")
    ok = (images >= low) & (images <= high)
    return ok.all(dim=-3, keepdim=True)
