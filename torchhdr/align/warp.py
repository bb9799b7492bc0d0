"""Warping of exposure stacks with the valid-pixel mask of every warped frame.

* :func:`apply_shifts` / :func:`warp_shifts`: integer translations, no resampling (values are copied exactly).
* :func:`warp_homography`: ``out(p) = frame(H p)`` with bilinear sampling (``H`` maps reference pixel coordinates
  to frame coordinates, DESIGN.md section 2).
* :func:`warp_flow`: backward dense flow, ``out(p) = src(p + flow(p))``, bilinear.
* :func:`common_valid_region` / :func:`crop_to_valid`: the largest rectangle valid in every frame.

Masks are bool ``(B, N, 1, H, W)``, True where the output pixel was sampled from inside the source frame (for
bilinear warps: all four neighbours inside), so merges can ignore the filled borders (``merge.debevec`` takes the
mask). Pixel coordinates are pixel centres ``0 .. W - 1`` (the ``align_corners=True`` convention of
``grid_sample``); the bilinear sampler gathers the four neighbours itself, so integer coordinates copy pixels
exactly (no normalised-coordinate rounding) and the result is differentiable in values and coordinates.
"""

from __future__ import annotations

import torch

from ..core.checks import (
    check_choice,
    check_float,
    check_mask,
    check_same_device,
    check_tensor,
)
from ..core.errors import ConfigError, DTypeError, ShapeError
from ..core.numerics import codes_to_float
from ..core.registry import HDROp, register_op

__all__ = [
    "WARP_TRANSFORMS",
    "Warp",
    "apply_shifts",
    "common_valid_region",
    "crop_to_valid",
    "warp",
    "warp_flow",
    "warp_homography",
    "warp_shifts",
]

#: transforms the ``align.warp`` op can apply
WARP_TRANSFORMS = ("shifts", "homography", "flow")

#: tolerance (pixels) of the inside test of bilinear warps: coordinates within it of the border count as inside
_EDGE_EPS = 1e-3


def _check_images(images: torch.Tensor) -> tuple[int, ...]:
    check_tensor(images, "images")
    if images.dim() != 5:
        raise ShapeError(f"images: expected (B, N, C, H, W), got shape {tuple(images.shape)}")
    return tuple(images.shape)


def _check_shifts(shifts: torch.Tensor, b: int, n: int) -> None:
    check_tensor(shifts, "shifts")
    if shifts.is_floating_point() or shifts.is_complex() or shifts.dtype == torch.bool:
        raise DTypeError(f"shifts: expected an integer tensor of pixels, got dtype {shifts.dtype}")
    if tuple(shifts.shape) != (b, n, 2):
        raise ShapeError(f"shifts: expected (B, N, 2) = ({b}, {n}, 2) matching images, got {tuple(shifts.shape)}")


def apply_shifts(
    images: torch.Tensor, shifts: torch.Tensor, *, crop: bool = False, fill: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Translate every frame by its integer shift without resampling: ``out[b, n](x, y) = images[b, n](x - dx, y - dy)``.

    ``(B, N, C, H, W), (B, N, 2) -> (B, N, C, H, W), (B, N, 1, H, W)``: with the shifts of
    :func:`~torchhdr.align.align_mtb` (or ``synthetic_stack(...).shifts``) the frames are realigned with the
    reference. The mask is True where the source pixel lies inside the frame; elsewhere the output is ``fill``.
    With ``crop=True`` the stack (and mask) are cropped to the rectangle valid in every frame of every stack
    (:func:`common_valid_region`), so the output is smaller and the mask all True.

    Args:
        images: ``(B, N, C, H, W)`` tensor (any dtype; values are copied exactly).
        shifts: ``(B, N, 2)`` integer ``(dx, dy)`` pixels.
        crop: crop to the common valid region.
        fill: value of the pixels shifted in from outside.

    Returns:
        ``(aligned, mask)``.

    Raises:
        ShapeError: wrong shapes. DTypeError: non-integer shifts. DeviceError: shifts on another device.

    Example:
        >>> im = torch.arange(4.0).reshape(1, 1, 1, 1, 4)
        >>> out, mask = apply_shifts(im, torch.tensor([[[1, 0]]]))
        >>> out.flatten().tolist(), mask.flatten().tolist()
        ([0.0, 0.0, 1.0, 2.0], [False, True, True, True])
    """
    b, n, c, h, w = _check_images(images)
    _check_shifts(shifts, b, n)
    check_same_device("images", images, "shifts", shifts)
    sh = shifts.to(torch.long)
    xs = torch.arange(w, device=images.device).reshape(1, 1, 1, w) - sh[:, :, 0, None, None]  # (B, N, 1, W)
    ys = torch.arange(h, device=images.device).reshape(1, 1, h, 1) - sh[:, :, 1, None, None]  # (B, N, H, 1)
    ok_x, ok_y = (xs >= 0) & (xs < w), (ys >= 0) & (ys < h)
    # separable gather: rows, then columns (expanded indices, no per-pixel index tensor)
    rows = torch.gather(images, 3, ys.clamp(0, h - 1)[:, :, None].expand(b, n, c, h, w))
    out = torch.gather(rows, 4, xs.clamp(0, w - 1)[:, :, None].expand(b, n, c, h, w))
    mask = (ok_y & ok_x)[:, :, None]  # (B, N, 1, H, W)
    out = out.masked_fill(~mask, fill) if images.dtype != torch.bool else out & mask
    if crop:
        return crop_to_valid(out, mask)
    return out, mask


def warp_shifts(
    images: torch.Tensor, shifts: torch.Tensor, *, crop: bool = False, fill: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Alias of :func:`apply_shifts` (integer translation warp without resampling).

    Example:
        >>> out, mask = warp_shifts(torch.ones(1, 2, 1, 3, 3), torch.tensor([[[0, 0], [0, 1]]]))
        >>> mask[0, 1, 0].tolist()
        [[False, False, False], [True, True, True], [True, True, True]]
    """
    return apply_shifts(images, shifts, crop=crop, fill=fill)


def _sample(images: torch.Tensor, px: torch.Tensor, py: torch.Tensor, fill: float, mode: str):
    """Sample ``images`` ``(M, C, H, W)`` at pixel coordinates ``px, py`` ``(M, H, W)`` (pixel centres at
    integers), bilinear or nearest; returns the samples and the inside mask ``(M, 1, H, W)``. Integer coordinates
    copy pixels exactly (weights 0 / 1); differentiable in the values and the coordinates."""
    m, c, h, w = images.shape
    inside = (px >= -_EDGE_EPS) & (px <= w - 1 + _EDGE_EPS) & (py >= -_EDGE_EPS) & (py <= h - 1 + _EDGE_EPS)
    px = torch.where(inside, px, torch.zeros_like(px)).clamp(0, w - 1)
    py = torch.where(inside, py, torch.zeros_like(py)).clamp(0, h - 1)
    flat = images.reshape(m, c, h * w)

    def tap(ix: torch.Tensor, iy: torch.Tensor) -> torch.Tensor:
        idx = (iy * w + ix).reshape(m, 1, h * w).expand(m, c, h * w)
        return torch.gather(flat, 2, idx).reshape(m, c, h, w)

    if mode == "nearest":
        out = tap(torch.floor(px + 0.5).long().clamp(max=w - 1), torch.floor(py + 0.5).long().clamp(max=h - 1))
    else:
        x0f, y0f = torch.floor(px), torch.floor(py)
        fx, fy = (px - x0f).unsqueeze(1).to(images.dtype), (py - y0f).unsqueeze(1).to(images.dtype)
        x0, y0 = x0f.long(), y0f.long()
        x1, y1 = (x0 + 1).clamp(max=w - 1), (y0 + 1).clamp(max=h - 1)
        top = tap(x0, y0) * (1 - fx) + tap(x1, y0) * fx
        bottom = tap(x0, y1) * (1 - fx) + tap(x1, y1) * fx
        out = top * (1 - fy) + bottom * fy
    inside = inside.unsqueeze(1)
    return torch.where(inside, out, torch.full_like(out, fill)), inside


def warp_homography(
    images: torch.Tensor, homography: torch.Tensor, *, mode: str = "bilinear", fill: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp every frame into the reference view with its homography: ``out[b, n](p) = images[b, n](H[b, n] p)``.

    ``(B, N, C, H, W), (B, N, 3, 3) -> (B, N, C, H, W), (B, N, 1, H, W)``. ``H`` maps reference pixel coordinates
    (homogeneous ``(x, y, 1)``, pixel centres at integers) to frame ``n`` (DESIGN.md section 2); an integer
    translation ``H = [[1, 0, -dx], [0, 1, -dy], [0, 0, 1]]`` reproduces :func:`apply_shifts` exactly. The mask is
    True where ``H p`` falls inside the frame (within 1e-3 px), so that every bilinear neighbour is a frame pixel;
    points behind the camera (``w <= 0``) are invalid. Differentiable in the images and the homography.

    Args:
        images: float stack ``(B, N, C, H, W)``.
        homography: float ``(B, N, 3, 3)`` (or ``(N, 3, 3)`` / ``(3, 3)``, broadcast).
        mode: ``"bilinear"`` or ``"nearest"``.
        fill: value outside the source frame.

    Returns:
        ``(warped, mask)``.

    Raises:
        ShapeError / DTypeError: bad shapes or dtypes. ConfigError: bad ``mode``. DeviceError: mixed devices.

    Example:
        >>> im = torch.arange(16.0).reshape(1, 1, 1, 4, 4)
        >>> hom = torch.tensor([[1.0, 0, 1], [0, 1, 0], [0, 0, 1]])  # reads x + 1: content moves left
        >>> out, mask = warp_homography(im, hom)
        >>> out[0, 0, 0, 0].tolist(), mask[0, 0, 0, 0].tolist()
        ([1.0, 2.0, 3.0, 0.0], [True, True, True, False])
    """
    b, n, c, h, w = _check_images(images)
    check_float(images, "images")
    check_choice(mode, "mode", ("bilinear", "nearest"))
    check_tensor(homography, "homography")
    check_float(homography, "homography")
    if homography.shape[-2:] != (3, 3) or homography.dim() > 4:
        raise ShapeError(f"homography: expected (B, N, 3, 3) = ({b}, {n}, 3, 3), got {tuple(homography.shape)}")
    try:
        hom = homography.expand(b, n, 3, 3)
    except RuntimeError:
        raise ShapeError(f"homography: expected (B, N, 3, 3) = ({b}, {n}, 3, 3), got {tuple(homography.shape)}") from None
    check_same_device("images", images, "homography", homography)
    work = torch.float64 if images.dtype == torch.float64 else torch.float32
    hom = hom.to(work).reshape(b * n, 3, 3)
    ys, xs = torch.meshgrid(torch.arange(h, device=images.device, dtype=work),
                            torch.arange(w, device=images.device, dtype=work), indexing="ij")
    pts = torch.stack([xs, ys, torch.ones_like(xs)], dim=0).reshape(3, h * w)  # (3, HW)
    q = hom @ pts  # (BN, 3, HW)
    z = q[:, 2]
    front = z > torch.finfo(work).eps
    zs = torch.where(front, z, torch.ones_like(z))
    px = torch.where(front, q[:, 0] / zs, torch.full_like(z, -1e9)).reshape(b * n, h, w)
    py = torch.where(front, q[:, 1] / zs, torch.full_like(z, -1e9)).reshape(b * n, h, w)
    out, mask = _sample(images.reshape(b * n, c, h, w), px, py, fill, mode)
    return out.reshape(b, n, c, h, w), mask.reshape(b, n, 1, h, w)


def warp_flow(
    images: torch.Tensor, flow: torch.Tensor, *, mode: str = "bilinear", fill: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Backward warp by a dense flow: ``out(p) = src(p + flow(p))``, bilinear, with the valid mask.

    ``(B, N, C, H, W), (B, N, 2, H, W) -> (B, N, C, H, W), (B, N, 1, H, W)`` (per-frame flows), or for single
    images ``(B, C, H, W), (B, 2, H, W) -> (B, C, H, W), (B, 1, H, W)``. ``flow[:, 0]`` is dx, ``flow[:, 1]`` dy
    in pixels (DESIGN.md section 2). A constant integer flow ``(-dx, -dy)`` equals :func:`apply_shifts` by
    ``(dx, dy)``. Differentiable in the images and the flow.

    Args:
        images: float stack ``(B, N, C, H, W)`` or image ``(B, C, H, W)``.
        flow: float backward flow ``(B, N, 2, H, W)`` or ``(B, 2, H, W)`` matching ``images``.
        mode: ``"bilinear"`` or ``"nearest"``.
        fill: value where ``p + flow(p)`` leaves the frame.

    Returns:
        ``(warped, mask)``.

    Raises:
        ShapeError / DTypeError: bad shapes or dtypes. ConfigError: bad ``mode``. DeviceError: mixed devices.

    Example:
        >>> im = torch.arange(4.0).reshape(1, 1, 1, 4)
        >>> out, mask = warp_flow(im, torch.full((1, 2, 1, 4), 0.0).index_fill_(1, torch.tensor([0]), 0.5))
        >>> out.flatten().tolist(), mask.flatten().tolist()
        ([0.5, 1.5, 2.5, 0.0], [True, True, True, False])
    """
    check_tensor(images, "images")
    check_float(images, "images")
    check_choice(mode, "mode", ("bilinear", "nearest"))
    check_tensor(flow, "flow")
    check_float(flow, "flow")
    if images.dim() == 4:
        out, mask = warp_flow(images.unsqueeze(1), flow.unsqueeze(1) if flow.dim() == 4 else flow, mode=mode, fill=fill)
        return out.squeeze(1), mask.squeeze(1)
    b, n, c, h, w = _check_images(images)
    if tuple(flow.shape) != (b, n, 2, h, w):
        raise ShapeError(f"flow: expected (B, N, 2, H, W) = ({b}, {n}, 2, {h}, {w}), got {tuple(flow.shape)}")
    check_same_device("images", images, "flow", flow)
    work = torch.float64 if images.dtype == torch.float64 else torch.float32
    f = flow.to(work).reshape(b * n, 2, h, w)
    ys, xs = torch.meshgrid(torch.arange(h, device=images.device, dtype=work),
                            torch.arange(w, device=images.device, dtype=work), indexing="ij")
    out, mask = _sample(images.reshape(b * n, c, h, w), xs + f[:, 0], ys + f[:, 1], fill, mode)
    return out.reshape(b, n, c, h, w), mask.reshape(b, n, 1, h, w)


def common_valid_region(mask: torch.Tensor) -> tuple[int, int, int, int]:
    """The largest-area axis-aligned rectangle valid in every frame: ``(y0, y1, x0, x1)``, half-open.

    ``(B, N, 1, H, W)`` (or any ``(..., H, W)``) bool -> Python ints: ``mask[..., y0:y1, x0:x1]`` is all True in
    every frame and stack. Exact for the rectangles of integer shifts (their intersection); for other masks (e.g.
    homographies) the intersection is shrunk greedily from its bounding box, one row or column at a time (the
    side with most invalid pixels first), until it is fully valid. Empty intersection: ``(0, 0, 0, 0)``.

    Args:
        mask: bool tensor ``(..., H, W)``.

    Returns:
        ``(y0, y1, x0, x1)``.

    Raises:
        DTypeError / ShapeError: not a bool tensor with at least 2 dims.

    Example:
        >>> m = torch.ones(1, 2, 1, 4, 5, dtype=torch.bool)
        >>> m[0, 0, 0, :, 0] = False; m[0, 1, 0, 3, :] = False
        >>> common_valid_region(m)
        (0, 3, 1, 5)
    """
    check_tensor(mask, "mask")
    if mask.dtype != torch.bool:
        raise DTypeError(f"mask: expected a bool tensor (True = valid), got dtype {mask.dtype}")
    if mask.dim() < 2:
        raise ShapeError(f"mask: expected (..., H, W), got shape {tuple(mask.shape)}")
    h, w = mask.shape[-2:]
    m = mask.reshape(-1, h, w).all(dim=0).cpu() if mask.numel() else torch.zeros(h, w, dtype=torch.bool)
    rows = m.any(dim=1).nonzero().flatten()
    cols = m.any(dim=0).nonzero().flatten()
    if rows.numel() == 0:
        return 0, 0, 0, 0
    y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    bad = ~m
    while y1 > y0 and x1 > x0:
        sub = bad[y0:y1, x0:x1]
        if not bool(sub.any()):
            return y0, y1, x0, x1
        counts = [int(sub[0].sum()), int(sub[-1].sum()), int(sub[:, 0].sum()), int(sub[:, -1].sum())]
        k = max(range(4), key=lambda i: counts[i])
        if k == 0:
            y0 += 1
        elif k == 1:
            y1 -= 1
        elif k == 2:
            x0 += 1
        else:
            x1 -= 1
    return 0, 0, 0, 0


def crop_to_valid(images: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Crop a stack and its mask to :func:`common_valid_region` of the mask.

    ``(..., H, W), (..., H, W) bool -> (..., h, w), (..., h, w)`` (the mask of the crop is all True).

    Example:
        >>> out, mask = apply_shifts(torch.rand(1, 2, 3, 6, 8), torch.tensor([[[0, 0], [2, -1]]]))
        >>> [t.shape[-2:] for t in crop_to_valid(out, mask)]
        [torch.Size([5, 6]), torch.Size([5, 6])]
    """
    check_tensor(images, "images")
    check_mask(mask, images.shape)
    y0, y1, x0, x1 = common_valid_region(mask)
    return images[..., y0:y1, x0:x1], mask[..., y0:y1, x0:x1]


def warp(
    images: torch.Tensor,
    shifts: torch.Tensor | None = None,
    homography: torch.Tensor | None = None,
    flow: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
    *,
    transform: str = "shifts",
    crop: bool = False,
    fill: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp a stack by the chosen alignment (the ``align.warp`` pipeline step), returning the valid mask.

    ``(B, N, C, H, W)`` + one of ``shifts (B, N, 2)`` / ``homography (B, N, 3, 3)`` / ``flow (B, N, 2, H, W)``
    ``[, mask (B, N, 1, H, W)] -> (B, N, C, H, W), (B, N, 1, H, W)``. The output mask is the warp's valid mask,
    ANDed with the input ``mask`` (e.g. motion masks, in frame coordinates) warped along (nearest for shifts; a
    bilinear warp keeps a pixel only where all its sources are valid). Feed it to ``merge.debevec`` so that the
    filled borders never enter the merge.

    uint8 codes ``z = 255 x`` (8-bit frames as read) stay codes under ``shifts``, which only move pixels (the
    frames that ``z / 255`` would give, as codes; invalid pixels get the code ``round(255 fill)``, so ``fill``
    must lie in [0, 1]); ``homography`` and ``flow`` resample, so there they become the float32 frames
    ``z / 255`` first (the float frames' result exactly).

    Args:
        images: stack ``(B, N, C, H, W)``, or uint8 codes.
        shifts / homography / flow: the transform named by ``transform`` (the others are ignored).
        mask: optional bool ``(B, N, 1, H, W)`` valid mask of the input frames.
        transform: ``"shifts"`` (:func:`apply_shifts`), ``"homography"`` (:func:`warp_homography`) or ``"flow"``
            (:func:`warp_flow`).
        crop: crop to the region valid in every frame (:func:`crop_to_valid`; changes the image size).
        fill: value of invalid pixels.

    Returns:
        ``(warped, mask)``: ``warped`` in the dtype of ``images`` (for uint8 codes: uint8 under ``shifts``,
        float32 otherwise).

    Raises:
        ConfigError: the chosen transform is missing, a bad ``transform``, or for uint8 codes a ``fill`` outside
            [0, 1]. Others as the warps.

    Example:
        >>> out, mask = warp(torch.rand(1, 3, 3, 8, 8), torch.tensor([[[1, 0], [0, 0], [0, -2]]]))
        >>> out.shape, int((~mask).sum())
        (torch.Size([1, 3, 3, 8, 8]), 24)
    """
    check_choice(transform, "transform", WARP_TRANSFORMS)
    given = {"shifts": shifts, "homography": homography, "flow": flow}[transform]
    if given is None:
        raise ConfigError(f"warp: transform={transform!r} needs '{transform}', which was not given "
                          f"(an alignment step such as align.mtb writes 'shifts')")
    if mask is not None:
        check_mask(mask, images.shape)
        if mask.shape[2] != 1:
            raise ShapeError(f"mask: expected (B, N, 1, H, W), got {tuple(mask.shape)}")
        check_same_device("images", images, "mask", mask)
    if images.dtype == torch.uint8 and transform == "shifts":  # codes stay codes: the fill as a code
        if not (isinstance(fill, (int, float)) and 0.0 <= fill <= 1.0):
            raise ConfigError(f"fill: uint8 codes are filled with the code round(255 fill), so fill must lie in "
                              f"[0, 1], got {fill!r}")
        fill = float(round(255.0 * fill))
    elif images.dtype == torch.uint8:  # resampling: the float32 frames z / 255
        images = codes_to_float(images)
    if transform == "shifts":
        out, valid = apply_shifts(images, given, fill=fill)
        if mask is not None:
            valid = valid & apply_shifts(mask.expand(images.shape[:2] + (1,) + images.shape[3:]), given)[0]
    else:
        fn = warp_homography if transform == "homography" else warp_flow
        out, valid = fn(images, given, fill=fill)
        if mask is not None:
            m, _ = fn(mask.expand(images.shape[:2] + (1,) + images.shape[3:]).to(out.dtype), given, fill=0.0)
            valid = valid & (m >= 1.0 - 1e-4)
    if crop:
        return crop_to_valid(out, valid)
    return out, valid


@register_op(
    "align.warp",
    inputs=("images",),
    optional_inputs=("shifts", "homography", "flow", "mask"),
    outputs=("images", "mask"),
    function=warp,
    differentiable=True,
    compilable=False,
    deterministic=True,
    codes=True,
)
class Warp(HDROp):
    """Warp the stack by its alignment (shifts, homography or flow) and write the valid mask.

    ``forward(images, shifts=None, homography=None, flow=None, mask=None) -> (images, mask)``; in a pipeline the
    warped stack replaces ``images`` and the mask is written to ``mask`` (read by ``merge.debevec``). See
    :func:`warp` for the arguments.

    Example:
        >>> op = Warp(transform="shifts")
        >>> out, mask = op(torch.rand(1, 2, 3, 4, 4), shifts=torch.tensor([[[0, 0], [1, 1]]]))
        >>> mask[0, 1, 0, 0].tolist()
        [False, False, False, False]
    """

    def __init__(self, *, transform: str = "shifts", crop: bool = False, fill: float = 0.0) -> None:
        super().__init__()
        check_choice(transform, "transform", WARP_TRANSFORMS)
        if not isinstance(crop, bool):
            raise ConfigError(f"crop: expected a bool, got {crop!r}")
        if isinstance(fill, bool) or not isinstance(fill, (int, float)):
            raise ConfigError(f"fill: expected a number, got {fill!r}")
        self._store_config(transform=transform, crop=crop, fill=float(fill))

    def forward(
        self,
        images: torch.Tensor,
        shifts: torch.Tensor | None = None,
        homography: torch.Tensor | None = None,
        flow: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return warp(images, shifts, homography, flow, mask, **self.get_config())
