"""Shared engine of the per-pixel weighted-average merges (:mod:`.debevec` log domain, :mod:`.linear`,
:mod:`.robertson`).

Both merges estimate, per pixel and channel, ``E = sum_n w_n f(g(Z_n) / t_n) / sum_n w_n`` with ``f = log`` (then
``exp`` of the mean) or ``f = identity``. The work is organised for few passes over memory:

* the inverse response divided by each exposure time, ``g / t_n``, and its level-to-level slope are precomputed as
  small per-frame tables ``(N, B, C, L)``, so ``g(Z_n) / t_n`` (linear interpolation between levels) costs one
  truncation and two gathers per value, and ``- ln t_n`` needs no pass of its own;
* the image is processed in blocks of rows (about 2^17 values per CPU thread, whole images on GPU) so that every
  temporary stays in cache; the blocks are written into preallocated outputs (autograd records the slice copies, so the
  result stays differentiable);
* nothing of size ``(B, N, C, H, W)`` is materialised beyond the input itself;
* uint8 codes ``z`` (8-bit frames as read) are looked up in per-code tables of ``g(Z) / t_n``, its log and the
  weight, made by the same operations on the 256 float values ``z / 255`` (:func:`_code_tables`): no interpolation,
  log or weight arithmetic per pixel and no value pass; the other paths convert codes to those floats;
* on CPU (:func:`_host_syncs_free`) the shortest / longest frame of each stack is picked on the host and a block
  in which every channel has an informative frame is written as ``acc / wsum`` without the fallback blend.

Saturation safety: a frame is *informative* for a pixel and channel when its (unmasked) weight is above the
weighting function's clip floor (:func:`~torchhdr.merge.weights.weight_floor`: 0 for the hat, i.e. ``0 < Z < 1``;
OpenCV's 1e-6 epsilon for ``"opencv"``, i.e. 8-bit levels 1..254). A channel with no informative frame (all frames
saturated, all black, or all masked out) cannot be estimated; it takes ``g(Z) / t`` of the shortest exposure when
that frame's value is ``>= 0.5`` (the saturated side: the shortest exposure gives the tightest lower bound) and of
the longest exposure otherwise (the black side: the longest exposure gives the tightest upper bound). The test is
made as ``g(Z_short) >= g(0.5)``, which is the same for an increasing response and needs no extra pass. The fallback
ignores masks (it is a last resort and the pixel is flagged). ``valid`` is False wherever any channel fell back.

Two paths share these rules. The fast path above serves ``hat`` / ``opencv`` weights with ``weight_mode`` channel or
mean and ``clip_mode="channel"`` (the OpenCV-compatible defaults, unchanged). :func:`general_merge` serves every
weighting of :mod:`.weights`, the luminance-shared mode, ``clip_mode="any"``, noise parameters (Granados
iterations, per-pixel gain), the Robertson estimator and the weight maps themselves; it evaluates ``g(Z)`` and
``g'(Z)`` of all frames of a block of rows at once (so winner-take-all weights see every frame) and gives the same
results as the fast path where both apply (tested).
"""

from __future__ import annotations

import itertools
import math

import torch

from ..core.checks import (
    check_choice,
    check_exposure,
    check_frames,
    check_mask,
    check_range,
    check_response,
    check_same_device,
    value_checks_enabled,
)
from ..core.errors import ConfigError
from ..core.numerics import accum_dtype, codes_to_float
from .weights import (
    _CROSS_FRAME,
    _OPENCV_EPS,
    EXPOSURE_SCALED_WEIGHTS,
    MERGE_WEIGHTS,
    _base_weights,
    check_noise,
    response_at,
)

__all__ = [
    "CLIP_MODES",
    "MERGE_ESTIMATORS",
    "MERGE_WEIGHT_MODES",
    "check_merge_args",
    "check_merge_inputs",
    "general_merge",
    "merge",
    "weighted_merge",
]

#: how per-channel weights are combined: ``"channel"`` (each channel its own), ``"mean"`` (OpenCV: the channel mean
#: of the weights, shared) or ``"luminance"`` (the weighting evaluated once on the Rec. 709 luminance of Z, g(Z) and
#: g'(Z) -- the channel mean for C != 3 -- and shared by all channels; seed 003 section 2: avoids colour casts)
MERGE_WEIGHT_MODES = ("channel", "mean", "luminance")
#: clipped channels: ``"channel"`` (each channel drops only its own clipped values) or ``"any"`` (a frame with any
#: clipped channel at a pixel is dropped for every channel there, as long as another frame is unclipped in all)
CLIP_MODES = ("channel", "any")
#: estimators of :func:`general_merge`: Debevec's log domain, the linear average (eq. 3.14), Robertson's ML merge
MERGE_ESTIMATORS = ("log", "linear", "robertson")
#: luminance coefficients of the "luminance" mode (Rec. 709, RGB order)
_REC709 = (0.2126, 0.7152, 0.0722)

#: values per block and CPU thread (keeps the ~15 live temporaries of a block in cache; measured best of 2^16..2^22
#: on a 2-core Sapphire Rapids VM). Scaling with the thread count keeps the per-thread share constant and halves
#: the number of OpenMP parallel regions with 2 threads, which matters when the cores are oversubscribed.
_CPU_BLOCK = 1 << 17
#: values per block on accelerators (one block per image in practice: launch overhead dominates there)
_GPU_BLOCK = 1 << 28


def check_merge_args(weights: str, weight_mode: str, clip_mode: str = "channel", noise=None,
                     iterations: int = 3) -> dict | None:
    """Validate the keyword arguments shared by the merges (also used by the modules' ``__init__``); returns the
    completed noise dict (or None)."""
    check_choice(weights, "weights", MERGE_WEIGHTS)
    check_choice(weight_mode, "weight_mode", MERGE_WEIGHT_MODES)
    check_choice(clip_mode, "clip_mode", CLIP_MODES)
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
        raise ConfigError(f"iterations: expected an int >= 0, got {iterations!r}")
    noise = check_noise(noise)
    if weights == "granados" and noise is None:
        raise ConfigError("weights='granados' needs noise parameters: noise={gain: K, read: sigma_R[, dark: D, "
                          "dark_frame: bool]} in the units of the inverse response (see torchhdr.merge.weights)")
    return noise


def check_merge_inputs(
    images: torch.Tensor,
    exposure: torch.Tensor,
    response: torch.Tensor,
    mask: torch.Tensor | None,
    weights: str,
    weight_mode: str,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Validate the merge inputs; returns the response expanded to ``(B, C, L)`` and the mask (or None)."""
    check_frames(images, "images")  # float: one aminmax pass for NaN / Inf / [0, 1]; uint8 codes: none needed
    check_choice(weights, "weights", MERGE_WEIGHTS)
    check_choice(weight_mode, "weight_mode", MERGE_WEIGHT_MODES)
    b, n, c, h, w = images.shape
    exposure = check_exposure(exposure, b, n, "exposure")
    check_same_device("images", images, "exposure", exposure)
    lut = check_response(response, b, c, "response")
    check_same_device("images", images, "response", lut)
    check_range(lut.detach(), "response", 0.0, None)
    if mask is not None:
        if isinstance(mask, torch.Tensor) and mask.dim() == 4:  # (B, 1, H, W): one mask for every frame
            mask = mask.unsqueeze(1)
        mask = check_mask(mask, (b, n, c, h, w), "mask")
        check_same_device("images", images, "mask", mask)
    return lut, mask


def _is_row_major(x: torch.Tensor) -> bool:
    """True when the strides of the non-singleton dims decrease (slices of such a tensor give dense results)."""
    strides = [st for st, sz in zip(x.stride(), x.shape) if sz > 1]
    return all(a >= bb for a, bb in itertools.pairwise(strides)) and (not strides or strides[-1] == 1)


def _opencv_level_weights(z: torch.Tensor) -> torch.Tensor:
    """OpenCV's triangle weights in level units: ``max(min(k, 255 - k), 1e-6)`` with ``k = round(255 z)``.

    Equal to ``255 * weights_opencv(z)`` (``k = 127`` and ``k = 128`` both give 127, levels 0 and 255 give the
    epsilon) but made of cheap float passes instead of an int64 table lookup.
    """
    k = z.detach().mul(255.0).round_()
    return torch.minimum(k, 255.0 - k).clamp_min_(_OPENCV_EPS)


def weighted_merge(
    images: torch.Tensor,
    exposure: torch.Tensor,
    lut: torch.Tensor,
    *,
    weights: str,
    weight_mode: str,
    mask: torch.Tensor | None,
    log_domain: bool,
    block: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The merge proper on validated inputs (see the module docstring). Returns ``(radiance, valid)``.

    ``block`` overrides the number of values per block of rows (tests use it to exercise the block seams).
    """
    b, n_frames, c, h, w = images.shape
    codes = images.dtype == torch.uint8
    out_dtype = torch.float32 if codes else images.dtype
    dt = accum_dtype(out_dtype)
    dev = images.device
    n_levels = lut.shape[-1]

    radiance = torch.empty((b, c, h, w), dtype=out_dtype, device=dev)
    valid = torch.empty((b, 1, h, w), dtype=torch.bool, device=dev)
    if radiance.numel() == 0:
        return radiance, valid

    finfo = torch.finfo(dt)
    tiny = finfo.tiny
    out_max = torch.finfo(out_dtype).max
    log_max = math.log(out_max) - 1e-3  # exp of it is finite in the output dtype

    # Per-frame tables of g / t_n and of its slope between levels (last slope 0: z = 1 hits level L-1 exactly),
    # flattened over (B, C, L) so that one int32 index_select per table serves every stack and channel. In the log
    # domain the table is floored at `tiny`, so every interpolated value is > 0 and its log finite.
    g = lut.to(dt)
    inv_t = 1.0 / exposure.to(dt)  # (B, N)
    tab = (g.unsqueeze(0) * inv_t.t()[:, :, None, None]).clamp(tiny if log_domain else 0.0, finfo.max)  # (N,B,C,L)
    slope = torch.cat([tab[..., 1:] - tab[..., :-1], torch.zeros_like(tab[..., :1])], dim=-1)
    offset = (torch.arange(b * c, device=dev, dtype=torch.int32) * n_levels).view(b, c, 1, 1)

    # the shortest / longest exposure of each stack, as (B, 1, 1, 1) 0/1 lerp weights per frame, and the value
    # g(0.5) / t_short that tells the saturated side (g(Z_short) >= g(0.5), i.e. Z_short >= 0.5) from the black one
    short_idx = exposure.argmin(dim=1)
    is_short = torch.nn.functional.one_hot(short_idx, n_frames).to(dt)  # (B, N)
    is_long = torch.nn.functional.one_hot(exposure.argmax(dim=1), n_frames).to(dt)
    # on CPU the frame indices are read once (no device to sync) and the candidates picked without a pass
    pick = None
    if _host_syncs_free(dev):
        sl, ll = short_idx.tolist(), exposure.argmax(dim=1).tolist()
        pick = (sl, ll, len(set(sl)) == 1 and len(set(ll)) == 1, set(sl) | set(ll))
    tab_short = tab[short_idx, torch.arange(b, device=dev)]  # (B, C, L)
    mid = 0.5 * (n_levels - 1)
    m0 = math.floor(mid)
    m1 = min(m0 + 1, n_levels - 1)
    sat_threshold = (tab_short[..., m0] + (mid - m0) * (tab_short[..., m1] - tab_short[..., m0])).view(b, c, 1, 1)

    tab = tab.reshape(n_frames, -1)
    slope = slope.reshape(n_frames, -1)

    floor = _OPENCV_EPS if weights == "opencv" else 0.0  # in the level units of the opencv weights below
    reuse_pos = weights == "opencv" and n_levels == 256  # round(255 z) == round(pos)
    if codes:  # every value a code can take: the float path's own arithmetic on the 256 frames values z / 255
        lv = _code_tables(tab, slope, offset, b, c, n_levels, dt, weights, reuse_pos, log_domain)
    track_max = weight_mode == "mean" or floor > 0.0
    clamp_inputs = not value_checks_enabled()  # values were range-checked otherwise: skip the pass
    needs_grad = torch.is_grad_enabled() and (images.requires_grad or lut.requires_grad or exposure.requires_grad)
    write_direct = not needs_grad and dt == out_dtype  # compute the final lerp straight into the output slice

    if mask is not None:
        mask = mask.expand(b, n_frames, mask.shape[2], h, w)
    if not _is_row_major(images):  # e.g. a permuted channels-last array: one copy, so every block is dense
        images = images.contiguous()

    if block is None:
        block = _CPU_BLOCK * max(1, torch.get_num_threads()) if dev.type == "cpu" else _GPU_BLOCK
    rows = max(1, block // max(1, b * c * w))

    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        acc = wsum = wmax = fb_short = fb_long = None
        for i in range(n_frames):
            if codes:  # gathers of the per-code tables (no interpolation, no log, no weight arithmetic)
                idx = images[:, i, :, r0:r1].to(torch.int32).add_(lv["offset"]).view(-1)
                wc = lv["weight"].index_select(0, idx).view(b, c, -1, w)
                # g(Z) / t itself only where a fallback candidate or the linear term needs it (a gather is slow)
                val = (lv["value"][i].index_select(0, idx).view_as(wc)
                       if not log_domain or pick is None or i in pick[3] else None)
                term = lv["term"][i].index_select(0, idx).view_as(wc) if log_domain else val
            else:
                z = images[:, i, :, r0:r1].to(dt)
                if clamp_inputs:
                    z = z.clamp(0.0, 1.0)
                # g(Z) / t_i by linear interpolation between the L levels (int truncation == floor for pos >= 0)
                pos = z * (n_levels - 1)
                idx = pos.detach().int().add_(offset).view(-1)
                val = tab[i].index_select(0, idx).view_as(pos)
                val = torch.addcmul(val, slope[i].index_select(0, idx).view_as(pos), torch.frac(pos))
                wc = _fast_weights(z, pos, weights, reuse_pos)
                term = torch.log(val) if log_domain else val
            if mask is not None:
                wc = wc * mask[:, i, :, r0:r1].to(dt)
            wi = wc.sum(dim=1, keepdim=True) if weight_mode == "mean" else wc
            if acc is None:
                acc = wi * term
                wsum = wi if write_direct else wi.clone()  # wi is a fresh tensor; autograd saved it for acc
                wmax = wc.detach().clone() if track_max else None
            else:
                acc.addcmul_(wi, term)
                wsum.add_(wi)
                if wmax is not None:
                    torch.maximum(wmax, wc.detach(), out=wmax)
            # fallback candidates: g(Z) / t of each stack's shortest and longest frame
            if pick is None:  # a lerp with 0/1 weights selects exactly, without a sync
                if i == 0:
                    fb_short = fb_long = val
                else:
                    fb_short = torch.lerp(fb_short, val, is_short[:, i].view(b, 1, 1, 1))
                    fb_long = torch.lerp(fb_long, val, is_long[:, i].view(b, 1, 1, 1))
            elif pick[2]:  # one shortest / longest frame for every stack: keep a reference, no pass
                fb_short = val if i == pick[0][0] else fb_short
                fb_long = val if i == pick[1][0] else fb_long
            else:  # per stack: copy its slice into this block's own buffers
                if i == 0:
                    fb_short, fb_long = torch.empty_like(wc), torch.empty_like(wc)
                for bi in range(b):
                    if pick[0][bi] == i:
                        fb_short[bi] = val[bi]
                    if pick[1][bi] == i:
                        fb_long[bi] = val[bi]
        # > 0 where the channel has an informative frame
        flags = wmax.sub_(floor) if wmax is not None else wsum.detach()
        if write_direct and pick is not None and bool(flags.amin() > 0):  # CPU, a block without fallbacks
            dst = radiance[:, :, r0:r1]
            torch.div(acc, wsum.clamp_min_(tiny), out=dst)  # what the lerp below gives with every flag 1
            if log_domain:
                dst.clamp_max_(log_max).exp_()
            valid[:, :, r0:r1] = True
            continue
        est = acc / wsum.clamp_min(tiny)
        if log_domain:
            est = torch.exp(est.clamp_max(log_max))
        # 1.0 where the channel has an informative frame, else 0.0 (float flags: bool ops are slow on CPU)
        informative = (flags if wmax is not None else flags.clone()).sign_().clamp_min_(0.0)
        saturated_side = fb_short.detach().sub(sat_threshold).sign_().add_(1.0).clamp_max_(1.0)
        fallback = torch.lerp(fb_long, fb_short, saturated_side)
        if write_direct:
            torch.lerp(fallback, est, informative, out=radiance[:, :, r0:r1])
        else:
            est = torch.lerp(fallback, est, informative)
            radiance[:, :, r0:r1] = est.clamp_max(out_max) if out_max < finfo.max else est
        valid[:, :, r0:r1] = informative.amin(dim=1, keepdim=True) > 0.5
    return radiance, valid


def _host_syncs_free(device: torch.device) -> bool:
    """Whether reading a small tensor on the host costs nothing (CPU): the fast path then picks the fallback frames
    and skips fallback-free blocks with host decisions; elsewhere it stays sync-free (0/1 lerps)."""
    return device.type == "cpu"


def _fast_weights(z: torch.Tensor, pos: torch.Tensor, weights: str, reuse_pos: bool) -> torch.Tensor:
    """The fast path's per-channel weights of frames ``z`` (``pos = z (L - 1)``)."""
    if weights == "hat":
        return torch.minimum(z, 1.0 - z)  # == weights_hat(z) on [0, 1]
    # OpenCV's table in level units: max(min(k, 255 - k), eps), k = round(255 z)
    k = pos.detach().round() if reuse_pos else z.detach().mul(255.0).round_()
    return torch.minimum(k, 255.0 - k).clamp_min_(_OPENCV_EPS)


def _code_tables(tab, slope, offset, b: int, c: int, n_levels: int, dt: torch.dtype, weights: str,
                 reuse_pos: bool, log_domain: bool) -> dict[str, torch.Tensor]:
    """Per-code tables of the fast path for uint8 codes ``k``: ``g(Z) / t_n``, its log and the weight at
    ``Z = k / 255``, computed by the float path's own operations on the 256 values ``z = float32(k / 255)`` that
    the float frames hold (so the codes' merge equals the float frames' to float32 rounding: ATen's vectorised and
    scalar loops may round an op differently by an ulp), flattened over ``(B, C, 256)`` for one int32
    ``index_select`` per table; ``offset`` ``(B, C, 1, 1)`` turns a code into its index."""
    z = (torch.arange(256, device=tab.device, dtype=torch.float32) / 255.0).to(dt).expand(b, c, 256)
    pos = z * (n_levels - 1)
    idx = pos.detach().int().add_(offset.view(b, c, 1)).view(-1)
    frac = torch.frac(pos)
    value = torch.stack([torch.addcmul(t.index_select(0, idx).view_as(pos), s.index_select(0, idx).view_as(pos),
                                       frac) for t, s in zip(tab, slope)]).flatten(1)  # (N, B C 256)
    return {
        "value": value,
        "term": torch.log(value) if log_domain else value,
        "weight": _fast_weights(z, pos, weights, reuse_pos).reshape(-1),
        "offset": (torch.arange(b * c, device=tab.device, dtype=torch.int32) * 256).view(b, c, 1, 1),
    }


def _fast_path_ok(weights: str, weight_mode: str, clip_mode: str, noise: dict | None, estimator: str) -> bool:
    return (weights in ("hat", "opencv") and weight_mode in ("channel", "mean") and clip_mode == "channel"
            and noise is None and estimator in ("log", "linear"))


def merge(
    images: torch.Tensor,
    exposure: torch.Tensor,
    response: torch.Tensor,
    mask: torch.Tensor | None,
    *,
    weights: str,
    weight_mode: str,
    clip_mode: str,
    noise: dict | None,
    iterations: int,
    estimator: str,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate and merge: the fast path where it applies, :func:`general_merge` otherwise."""
    noise = check_merge_args(weights, weight_mode, clip_mode, noise, iterations)
    lut, mask = check_merge_inputs(images, exposure, response, mask, weights, weight_mode)
    if _fast_path_ok(weights, weight_mode, clip_mode, noise, estimator):
        return weighted_merge(images, exposure, lut, weights=weights, weight_mode=weight_mode, mask=mask,
                              log_domain=estimator == "log")
    images = codes_to_float(images)
    rad, valid, _ = general_merge(images, exposure, lut, weights=weights, weight_mode=weight_mode,
                                  clip_mode=clip_mode, mask=mask, estimator=estimator, noise=noise,
                                  iterations=iterations)
    return rad, valid


def _pixel_gain(noise: dict | None, b: int, c: int, h: int, w: int, dev: torch.device, dt: torch.dtype):
    a = None if noise is None else noise.get("pixel_gain")
    if a is None:
        return None
    if a.shape[0] not in (1, b) or a.shape[1] not in (1, c) or tuple(a.shape[2:]) != (h, w):
        from ..core.errors import ShapeError

        raise ShapeError(f"noise.pixel_gain: expected (B, C, H, W) = ({b}, {c}, {h}, {w}) with B and C possibly 1, "
                         f"got {tuple(a.shape)}")
    if a.device != dev:
        from ..core.errors import DeviceError

        raise DeviceError(f"noise.pixel_gain: expected device {dev}, got {a.device}")
    return a.to(dt)


def general_merge(
    images: torch.Tensor,
    exposure: torch.Tensor,
    lut: torch.Tensor,
    *,
    weights: str,
    weight_mode: str,
    clip_mode: str,
    mask: torch.Tensor | None,
    estimator: str,
    noise: dict | None,
    iterations: int = 3,
    return_weights: bool = False,
    block: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Every weighting, mode and estimator on validated inputs. Returns ``(radiance, valid, weights or None)``.

    Per block of rows, with ``z, g(z), g'(z)`` of all frames ``(B, N, C, h, w)``:

    1. *usable* values: unclipped (``0 < Z < 1``; 8-bit levels 1..254 for ``"opencv"``) and inside the mask; with
       ``clip_mode="any"`` a frame with any unusable channel is unusable in all channels at pixels where some frame
       is usable in every channel;
    2. weights of the named function, per channel or on the shared (mean / luminance) quantities; winner-take-all
       picks among usable frames (in shared modes among frames usable in every channel, if any);
    3. ``W = w * usable`` (``clip_mode="any"``) or ``w * mask`` (``"channel"``: the weighting's own zero at clipped
       values, as in the fast path; shared weights then average a clipped channel's values, as OpenCV does);
       the Robertson estimator multiplies by ``t^2`` unless the weighting already contains it
       (:data:`~torchhdr.merge.weights.EXPOSURE_SCALED_WEIGHTS`);
    4. ``E = sum W E_n / sum W`` (linear / Robertson) or ``exp(sum W ln E_n / sum W)`` (log) with
       ``E_n = g(Z_n) / (a t_n)``; Granados weights are re-evaluated ``iterations`` times at the expected signal
       ``a t_n E`` of the current estimate (the first pass uses the observed ``g(Z_n)``);
    5. channels without a usable, positively weighted frame fall back as in the fast path; ``valid`` is False there.

    ``weights`` returned (when asked): ``W / sum_n W`` (0 where the sum is 0), ``(B, N, 1 or C, H, W)``.
    """
    b, n, c, h, w = images.shape
    out_dtype = images.dtype
    dt = accum_dtype(out_dtype)
    dev = images.device
    levels = lut.shape[-1]
    radiance = torch.empty((b, c, h, w), dtype=out_dtype, device=dev)
    valid = torch.empty((b, 1, h, w), dtype=torch.bool, device=dev)
    shared = weight_mode != "channel"
    per_channel_mask = mask is not None and mask.shape[2] == c and c > 1
    cw = c if (not shared or clip_mode == "any" or per_channel_mask) else 1
    wmap = torch.empty((b, n, cw, h, w), dtype=out_dtype, device=dev) if return_weights else None
    if radiance.numel() == 0:
        return radiance, valid, wmap

    finfo = torch.finfo(dt)
    tiny = finfo.tiny
    out_max = torch.finfo(out_dtype).max
    log_max = math.log(out_max) - 1e-3
    floor = _OPENCV_EPS / 255.0 if weights == "opencv" else 0.0
    lut_d = lut.to(dt)
    t = exposure.to(dt)[:, :, None, None, None]  # (B, N, 1, 1, 1)
    a_full = _pixel_gain(noise, b, c, h, w, dev, dt)
    if weight_mode == "luminance":
        lam = torch.tensor(_REC709, dtype=dt, device=dev) if c == 3 else torch.full((c,), 1.0 / c, dtype=dt,
                                                                                      device=dev)
        lam = lam.view(1, 1, c, 1, 1)
    else:
        lam = None
    ar = torch.arange(b, device=dev)
    short_idx, long_idx = exposure.argmin(dim=1), exposure.argmax(dim=1)
    scale_t = estimator == "robertson" and weights not in EXPOSURE_SCALED_WEIGHTS
    clamp_inputs = not value_checks_enabled()
    if mask is not None:
        mask = mask.expand(b, n, mask.shape[2], h, w)

    if block is None:
        block = _CPU_BLOCK * max(1, torch.get_num_threads()) if dev.type == "cpu" else (1 << 24)
    rows = max(1, block // max(1, b * n * c * w))

    def collapse(x: torch.Tensor) -> torch.Tensor:
        if weight_mode == "luminance":
            return (x * lam).sum(dim=2, keepdim=True)
        return x.mean(dim=2, keepdim=True)

    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        z = images[:, :, :, r0:r1].to(dt)
        if clamp_inputs:
            z = z.clamp(0.0, 1.0)
        lin, slope = response_at(lut_d, z)
        a = None if a_full is None else a_full[:, None, :, r0:r1]  # (B|1, 1, C|1, h, w)
        at = t if a is None else a * t
        est_n = lin / at  # per-frame estimates E_n, (B, N, C, h, w)

        if weights == "opencv":
            k = z.detach().mul(255.0).round()
            ok = (k > 0) & (k < 255)
        else:
            ok = (z > 0) & (z < 1)
        m = None if mask is None else mask[:, :, :, r0:r1]
        if m is not None:
            ok = ok & m
        if clip_mode == "any":
            frame_ok = ok.all(dim=2, keepdim=True)
            usable = torch.where(frame_ok.any(dim=1, keepdim=True), frame_ok, ok)
        else:
            usable = ok
        if shared:
            all_ok = usable.all(dim=2, keepdim=True)
            usable_w = torch.where(all_ok.any(dim=1, keepdim=True), all_ok, usable.any(dim=2, keepdim=True))
            zq, linq, slq = collapse(z), collapse(lin), collapse(slope)
            aq = None if a is None else (collapse(a.expand(-1, -1, c, -1, -1)) if a.shape[2] == c else a)
        else:
            usable_w, zq, linq, slq, aq = usable, z, lin, slope, a

        # weights, then the estimate; Granados re-weighs at the expected signal a t E of the current estimate
        est = None
        for _ in range(1 + (iterations if weights == "granados" else 0)):
            signal = None if est is None else (at * est).expand_as(lin)
            if weight_mode == "mean":  # OpenCV's rule: the channel mean of the per-channel weights
                wq = _base_weights(weights, z, lin, slope, t, noise=noise, levels=levels,
                                   usable=usable_w if weights in _CROSS_FRAME else None, signal=signal,
                                   pixel_gain=a).mean(dim=2, keepdim=True)
            else:
                sig = signal if (signal is None or not shared) else collapse(signal)
                wq = _base_weights(weights, zq, linq, slq, t, noise=noise, levels=levels, usable=usable_w,
                                   signal=sig, pixel_gain=aq)
            if clip_mode == "any":
                wq = wq * usable.to(dt)
            elif m is not None:
                wq = wq * m.to(dt)
            if scale_t:
                wq = wq * (t * t)
            wsum = wq.sum(dim=1, keepdim=True).clamp_min(tiny)
            if estimator == "log":
                e = (wq * torch.log(est_n.clamp_min(tiny))).sum(dim=1, keepdim=True) / wsum
                est = torch.exp(e.clamp_max(log_max))
            else:
                est = (wq * est_n).sum(dim=1, keepdim=True) / wsum
        est = est[:, 0]  # (B, C, h, w)

        # informative channels and the fallback of the fast path
        informative = (usable & (wq.detach() > floor)).any(dim=1)  # (B, C, h, w)
        z_s = z[ar, short_idx]
        e_s, e_l = est_n[ar, short_idx], est_n[ar, long_idx]
        fallback = torch.where(z_s.detach() >= 0.5, e_s, e_l)
        out = torch.where(informative, est, fallback)
        radiance[:, :, r0:r1] = out.clamp_max(out_max) if out_max < finfo.max else out
        valid[:, :, r0:r1] = informative.all(dim=1, keepdim=True)
        if wmap is not None:
            wsum = wq.sum(dim=1, keepdim=True)
            wn = torch.where(wsum > 0, wq / wsum.clamp_min(tiny), torch.zeros_like(wq))
            wmap[:, :, :, r0:r1] = wn.expand(b, n, cw, r1 - r0, w)
    return radiance, valid, wmap
