"""Homography alignment of hand-held exposure stacks from learning-free features (Tomaszewska & Mantiuk 2007).

Tomaszewska & Mantiuk align the frames of a hand-held bracket by matching SIFT key points and fitting, with RANSAC,
the homography of every frame to the reference; the features are found on exposure-normalised images so that the
same scene points look alike in every frame (seed 002, section 3.4.1). This module follows that recipe with tensor
code, batched over all stacks and frames at once (every frame keeps a fixed number ``K`` of key point slots, unused
ones are flagged):

1. exposure normalisation (:func:`homography_grey`): every frame is mapped to its partner's exposure by its
   intensity mapping function (histogram specification, :func:`~torchhdr.imf.imf_histogram`, or the motion-robust
   :func:`~torchhdr.imf.imf_robust`), then averaged over channels;
2. corners (:func:`detect_corners`): Harris (default; measured slightly more accurate) or Shi-Tomasi (``"gftt"``)
   response of the lightly blurred grey image, away from clipped (black or saturated) regions, whose contours move
   with the exposure; non-maximum suppression, the ``max_features`` strongest maxima above a floor (a flat frame
   has none), sub-pixel peaks by a parabola through the response along x and y;
3. descriptors (:func:`corner_descriptors`): upright SIFT descriptors (``kornia.feature.SIFTDescriptor``, no learned
   weights) of ``patch_size`` patches around the corners; upright is right for hand-held shake (a few degrees);
4. matches (:func:`match_descriptors`): mutual nearest neighbours that pass Lowe's ratio test, frame ``n`` against
   its partner (the neighbour towards the reference, or the reference), all pairs at once;
5. RANSAC (:func:`ransac_homography`): minimal 4-point hypotheses drawn from an explicit generator, solved in
   Hartley-normalised coordinates, MSAC scores of the transfer error in frame ``n``; the best hypothesis is polished
   by weighted DLT refits on its inliers (local optimisation) and Cauchy-weighted (IRLS) refits;
6. acceptance: the fit must have at least ``min_inliers`` inliers that are spread over the image (not collinear), a
   small predicted error at the image corners (parameter covariance propagated to the corners) and map the image
   to a convex quadrilateral of reasonable area. Frames that fail fall back to the MTB translation
   (:func:`~torchhdr.align.mtb_shift`) or the identity, with quality 0: never a silent garbage warp.

Convention (DESIGN.md section 2): ``homography[b, n]`` maps REFERENCE pixel coordinates ``(x, y, 1)`` (pixel centres
at integers) to frame ``n``'s, so ``warp_homography(images, homography)`` (``out(p) = frame_n(H p)``) brings every
frame onto the reference grid; the reference frame gets the identity.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ..core.checks import (
    check_choice,
    check_int,
    check_mask,
    check_positive,
    check_probability,
    check_same_device,
    check_stack,
    check_tensor,
)
from ..core.errors import ConfigError, ShapeError
from ..core.numerics import codes_to_float
from ..core.registry import HDROp, register_op
from ..imf.histogram import apply_imf, imf_histogram
from ..imf.robust import imf_robust
from .mtb import mtb_shift

__all__ = [
    "HOMOGRAPHY_DETECTORS",
    "HOMOGRAPHY_FALLBACKS",
    "HOMOGRAPHY_NORMALISATIONS",
    "HOMOGRAPHY_PAIRS",
    "AlignHomography",
    "align_homography",
    "corner_descriptors",
    "detect_corners",
    "estimate_homography",
    "homography_grey",
    "match_descriptors",
    "ransac_homography",
]

#: exposure normalisations of :func:`homography_grey`
HOMOGRAPHY_NORMALISATIONS = ("imf", "imf_robust", "none")
#: corner responses of :func:`detect_corners`
HOMOGRAPHY_DETECTORS = ("gftt", "harris")
#: which frame each frame is matched with: its neighbour towards the reference (chained) or the reference
HOMOGRAPHY_PAIRS = ("neighbour", "reference")
#: what a frame whose fit is rejected gets
HOMOGRAPHY_FALLBACKS = ("mtb", "identity")

#: response floor of a corner per detector (units of the [0, 1] grey image: Shi-Tomasi ~ gradient^2, Harris ~
#: gradient^4); a constant frame has none
_MIN_RESPONSE = {"gftt": 1e-7, "harris": 1e-14}
#: accepted fits: inlier std along their weakest direction >= this fraction of min(H, W) (no collinear sets)
_MIN_SPREAD = 0.04
#: accepted fits: area of the mapped reference image / image area within [1 / _MAX_AREA, _MAX_AREA]
_MAX_AREA = 2.0
#: weighted DLT refits of the best RANSAC hypothesis on its inliers
_LO_STEPS = 4
#: corners keep this many pixels from clipped (black or saturated) pixels
_CLIP_RADIUS = 4
#: IRLS refits after the local optimisation, Cauchy scale as a fraction of the inlier threshold
_IRLS_STEPS = 5
_IRLS_SCALE = 0.3
#: RANSAC hypotheses scored at once (memory: pairs x block x K)
_BLOCK = 128


# --------------------------------------------------------------------------------------------------------------
# 1. exposure-normalised grey images


def _resolve_reference(reference: object, frames: int) -> int:
    if reference is None:
        return frames // 2
    return check_int(reference, "reference", minimum=-frames, maximum=frames - 1) % frames


def _check_generator(generator: object) -> None:
    if generator is None or isinstance(generator, torch.Generator):
        return
    if isinstance(generator, bool) or not isinstance(generator, int) or generator < 0:
        raise ConfigError(f"generator: expected a torch.Generator, an int seed >= 0 or None, got {generator!r}")


def _make_generator(generator: torch.Generator | int | None) -> torch.Generator | None:
    if generator is None or isinstance(generator, torch.Generator):
        return generator
    return torch.Generator().manual_seed(generator)


def _check_stack_mask(images: torch.Tensor, mask: torch.Tensor | None) -> None:
    check_stack(images)
    if mask is not None:
        check_mask(mask, images.shape)
        if mask.shape[2] != 1:
            raise ShapeError(f"mask: expected (B, N, 1, H, W), got {tuple(mask.shape)}")
        check_same_device("images", images, "mask", mask)


def homography_grey(
    images: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    reference: int | None = None,
    normalise: str = "imf",
    generator: torch.Generator | int | None = 0,
) -> torch.Tensor:
    """Exposure-normalised grey frames, the images features are found on (Tomaszewska & Mantiuk 2007).

    ``(B, N, C, H, W)[, mask (B, N, 1, H, W)] -> (B, N, 1, H, W)``: every frame mapped to the reference's exposure
    by its intensity mapping function, then the mean over channels. Scene points therefore have about the same grey
    value in every frame (up to clipping and quantisation), which is what descriptor matching needs.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1].
        mask: optional bool ``(B, N, 1, H, W)``, True = valid (passed to the IMF estimate).
        reference: reference frame (negative counts from the end); ``None`` = middle frame ``N // 2``.
        normalise: ``"imf"`` (histogram specification, :func:`~torchhdr.imf.imf_histogram`; misalignment barely
            changes histograms), ``"imf_robust"`` (:func:`~torchhdr.imf.imf_robust`, for large moving objects) or
            ``"none"`` (grey of the raw frames).
        generator: RANSAC generator of ``"imf_robust"`` (a ``torch.Generator``, an int seed, or None).

    Returns:
        grey stack ``(B, N, 1, H, W)``, dtype and device of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack or mask. ConfigError: bad arguments.

    References:
        A. Tomaszewska and R. Mantiuk, "Image registration for multi-exposure high dynamic range image
        acquisition", WSCG 2007; M. D. Grossberg and S. K. Nayar, TPAMI 25(11), 2003 (IMFs).

    Example:
        >>> from torchhdr.testing import synthetic_stack
        >>> s = synthetic_stack(height=32, width=48, frames=3)
        >>> g = homography_grey(s.images)
        >>> m = g.mean(dim=(2, 3, 4))[0]  # every frame now has the reference's mean grey value
        >>> g.shape, bool(torch.allclose(m, m[1], atol=0.01))
        (torch.Size([1, 3, 1, 32, 48]), True)
    """
    _check_stack_mask(images, mask)
    check_choice(normalise, "normalise", HOMOGRAPHY_NORMALISATIONS)
    _check_generator(generator)
    ref = _resolve_reference(reference, images.shape[1])
    if normalise == "imf":
        images = apply_imf(imf_histogram(images, mask, reference=ref), images)
    elif normalise == "imf_robust":
        images = apply_imf(imf_robust(images, mask, reference=ref, generator=generator), images)
    return images.mean(dim=2, keepdim=True)


# --------------------------------------------------------------------------------------------------------------
# 2. corners


def _border(patch_size: int) -> int:
    return patch_size // 2 + 2


def detect_corners(
    grey: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    detector: str = "harris",
    max_features: int = 1000,
    nms_radius: int = 3,
    border: int = 18,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The strongest corners of every image, with sub-pixel positions.

    ``(M, 1, H, W)[, mask (M, 1, H, W)] -> keypoints (M, K, 2) float64 (x, y), valid (M, K) bool`` with
    ``K = max_features``: the ``K`` largest local maxima (over a ``(2 nms_radius + 1)^2`` window) of the corner
    response of the image blurred with a Gaussian of std 1, at least ``border`` pixels from the edges and, with a
    mask, at valid pixels whose ``nms_radius`` neighbourhood is valid. Slots beyond the maxima above a small response
    floor are invalid (a flat image has no corners). Sub-pixel offsets come from a parabola through the response
    at the peak and its two neighbours, along x and along y (at most half a pixel).

    Args:
        grey: images ``(M, 1, H, W)`` (e.g. :func:`homography_grey` flattened over ``(B, N)``).
        mask: optional bool ``(M, 1, H, W)``, True = usable.
        detector: ``"harris"`` (``kornia.feature.harris_response``, k = 0.04) or ``"gftt"`` (Shi-Tomasi minimum
            eigenvalue, ``kornia.feature.gftt_response``).
        max_features: ``K`` (>= 4).
        nms_radius: non-maximum suppression radius in pixels (>= 1).
        border: margin in pixels kept free of corners (>= 1; descriptors need half a patch).

    Returns:
        ``(keypoints, valid)``.

    Raises:
        ShapeError / DTypeError: bad image or mask. ConfigError: bad arguments.

    Example:
        >>> im = torch.zeros(1, 1, 40, 40); im[:, :, 20:, 20:] = 1.0; im[:, :, :20, :20] = 1.0  # X corner at 19.5
        >>> kp, ok = detect_corners(im, max_features=4, border=4)
        >>> [round(v, 3) for v in kp[0, 0].tolist()], int(ok.sum())
        ([19.5, 19.5], 1)
    """
    import kornia

    check_tensor(grey, "grey")
    if grey.dim() != 4 or grey.shape[1] != 1:
        raise ShapeError(f"grey: expected (M, 1, H, W), got {tuple(grey.shape)}")
    check_choice(detector, "detector", HOMOGRAPHY_DETECTORS)
    k = check_int(max_features, "max_features", minimum=4)
    r = check_int(nms_radius, "nms_radius", minimum=1)
    border = check_int(border, "border", minimum=1)
    m, _, h, w = grey.shape
    if mask is not None:
        check_mask(mask, grey.shape)
        check_same_device("grey", grey, "mask", mask)
    work = torch.float64 if grey.dtype == torch.float64 else torch.float32
    g = kornia.filters.gaussian_blur2d(grey.to(work), (7, 7), (1.0, 1.0), border_type="replicate")
    if detector == "gftt":
        resp = kornia.feature.gftt_response(g)
    else:
        resp = kornia.feature.harris_response(g, k=0.04)
    # ties (plateaus of equal response, e.g. at symmetric corners) are broken by a fixed low-discrepancy pattern
    # (relative 1e-4), so each plateau gives one maximum
    yy, xx = torch.meshgrid(torch.arange(h, device=grey.device, dtype=work),
                            torch.arange(w, device=grey.device, dtype=work), indexing="ij")
    tie = torch.frac(xx * 0.7548776662466927 + yy * 0.5698402909980532)
    sel = resp * (1.0 + 1e-4 * tie)
    peak = sel == F.max_pool2d(sel, 2 * r + 1, stride=1, padding=r)
    keep = peak & (resp > _MIN_RESPONSE[detector])
    inner = torch.zeros(h, w, dtype=torch.bool, device=grey.device)
    if h > 2 * border and w > 2 * border:
        inner[border : h - border, border : w - border] = True
    keep = keep & inner
    if mask is not None:
        # usable where the whole neighbourhood is valid (min-pool of the mask)
        ok = -F.max_pool2d(-mask.expand(m, 1, h, w).to(work), 2 * r + 1, stride=1, padding=r) > 0.5
        keep = keep & ok
    score = torch.where(keep, sel, torch.full_like(resp, -1.0)).reshape(m, h * w)
    kk = min(k, h * w)
    val, idx = torch.topk(score, kk, dim=1)
    valid = val > 0
    ys, xs = torch.div(idx, w, rounding_mode="floor"), idx % w
    flat = resp.reshape(m, h * w)

    def at(dy: int, dx: int) -> torch.Tensor:
        yy, xx = (ys + dy).clamp(0, h - 1), (xs + dx).clamp(0, w - 1)
        return flat.gather(1, yy * w + xx).to(torch.float64)

    c = at(0, 0)

    def offset(lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
        curv = lo - 2 * c + hi
        safe = torch.where(curv < 0, curv, -torch.ones_like(curv))
        return torch.where(curv < 0, 0.5 * (lo - hi) / safe, torch.zeros_like(curv)).clamp(-0.5, 0.5)

    fx, fy = offset(at(0, -1), at(0, 1)), offset(at(-1, 0), at(1, 0))
    kp = torch.stack([xs.to(torch.float64) + fx, ys.to(torch.float64) + fy], dim=-1)
    if kk < k:  # tiny images: pad the slots
        kp = torch.cat([kp, kp.new_zeros(m, k - kk, 2)], dim=1)
        valid = torch.cat([valid, valid.new_zeros(m, k - kk)], dim=1)
    return kp, valid


# --------------------------------------------------------------------------------------------------------------
# 3. descriptors


def corner_descriptors(grey: torch.Tensor, keypoints: torch.Tensor, *, patch_size: int = 32) -> torch.Tensor:
    """Upright SIFT descriptors of the patches around key points (``kornia.feature.SIFTDescriptor``).

    ``(M, 1, H, W), (M, K, 2) -> (M, K, 128)`` float32 (RootSIFT, unit length): the ``patch_size`` square patch
    centred on the rounded key point (clamped into the image; :func:`detect_corners` keeps corners half a patch
    from the edges). No orientation is assigned: upright descriptors suit hand-held shake of a few degrees and
    keep more distinctiveness than rotation-invariant ones. Patches are gathered, never looped over.

    Args:
        grey: images ``(M, 1, H, W)``.
        keypoints: ``(M, K, 2)`` ``(x, y)`` pixel positions.
        patch_size: patch side in pixels (>= 8).

    Returns:
        descriptors ``(M, K, 128)``.

    Raises:
        ShapeError / DTypeError: bad shapes. ConfigError: bad ``patch_size``.

    References:
        D. G. Lowe, "Distinctive image features from scale-invariant keypoints", IJCV 60(2), 2004;
        R. Arandjelovic and A. Zisserman, "Three things everyone should know to improve object retrieval" (RootSIFT),
        CVPR 2012.

    Example:
        >>> d = corner_descriptors(torch.rand(2, 1, 48, 48), torch.full((2, 5, 2), 24.0))
        >>> d.shape, bool(torch.allclose(d.norm(dim=-1), torch.ones(2, 5), atol=1e-4))
        (torch.Size([2, 5, 128]), True)
    """
    import kornia

    check_tensor(grey, "grey")
    check_tensor(keypoints, "keypoints")
    p = check_int(patch_size, "patch_size", minimum=8)
    if grey.dim() != 4 or grey.shape[1] != 1:
        raise ShapeError(f"grey: expected (M, 1, H, W), got {tuple(grey.shape)}")
    m, _, h, w = grey.shape
    if keypoints.dim() != 3 or keypoints.shape[0] != m or keypoints.shape[2] != 2:
        raise ShapeError(f"keypoints: expected (M, K, 2) = ({m}, K, 2), got {tuple(keypoints.shape)}")
    k = keypoints.shape[1]
    off = torch.arange(p, device=grey.device) - p // 2
    cx = torch.round(keypoints[..., 0]).long()
    cy = torch.round(keypoints[..., 1]).long()
    xx = (cx[..., None, None] + off.reshape(1, 1, 1, p)).clamp(0, w - 1)  # (M, K, 1, P)
    yy = (cy[..., None, None] + off.reshape(1, 1, p, 1)).clamp(0, h - 1)  # (M, K, P, 1)
    idx = (yy * w + xx).reshape(m, k * p * p)
    patches = grey.reshape(m, h * w).gather(1, idx).reshape(m * k, 1, p, p).to(torch.float32)
    sift = kornia.feature.SIFTDescriptor(p, rootsift=True).to(grey.device)
    return sift(patches).reshape(m, k, -1)


# --------------------------------------------------------------------------------------------------------------
# 4. matching


def match_descriptors(
    desc: torch.Tensor,
    valid: torch.Tensor,
    desc_ref: torch.Tensor,
    valid_ref: torch.Tensor,
    *,
    ratio: float = 0.85,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mutual nearest-neighbour matches that pass Lowe's ratio test, batched over pairs.

    ``(P, K, D), (P, K), (P, K', D), (P, K') -> index (P, K) long, matched (P, K) bool``: key point ``i`` of the
    first set matches ``index[p, i]`` of the reference set when each is the other's nearest neighbour (Euclidean
    descriptor distance) and the nearest distance is below ``ratio`` times the second nearest.

    Args:
        desc, valid: descriptors and slot validity of the frames.
        desc_ref, valid_ref: the same for the reference.
        ratio: Lowe's ratio in (0, 1].

    Returns:
        ``(index, matched)``.

    Raises:
        ShapeError: mismatched shapes. ConfigError: bad ``ratio``.

    Example:
        >>> d = torch.eye(4).expand(1, 4, 4)
        >>> ok = torch.ones(1, 4, dtype=torch.bool)
        >>> idx, m = match_descriptors(d.flip(1), ok, d, ok)
        >>> idx.tolist(), m.all().item()
        ([[3, 2, 1, 0]], True)
    """
    for name, t in (("desc", desc), ("valid", valid), ("desc_ref", desc_ref), ("valid_ref", valid_ref)):
        check_tensor(t, name)
    ratio = check_probability(ratio, "ratio")
    if (desc.dim() != 3 or desc_ref.dim() != 3 or desc.shape[0] != desc_ref.shape[0]
            or desc.shape[2] != desc_ref.shape[2] or tuple(valid.shape) != tuple(desc.shape[:2])
            or tuple(valid_ref.shape) != tuple(desc_ref.shape[:2])):
        raise ShapeError(
            f"desc (P, K, D), valid (P, K), desc_ref (P, K', D), valid_ref (P, K'): got {tuple(desc.shape)}, "
            f"{tuple(valid.shape)}, {tuple(desc_ref.shape)}, {tuple(valid_ref.shape)}"
        )
    p, k = valid.shape
    kr = valid_ref.shape[1]
    if kr < 2 or k == 0:
        return torch.zeros(p, k, dtype=torch.long, device=desc.device), torch.zeros_like(valid)
    d = torch.cdist(desc.to(torch.float32), desc_ref.to(torch.float32))  # (P, K, K')
    inf = torch.full_like(d, float("inf"))
    d = torch.where(valid[:, :, None] & valid_ref[:, None, :], d, inf)
    two, idx2 = torch.topk(d, 2, dim=2, largest=False)
    index = idx2[..., 0]
    back = d.argmin(dim=1)  # (P, K'): nearest frame key point of each reference key point
    mutual = back.gather(1, index) == torch.arange(k, device=d.device)
    ok = valid & torch.isfinite(two[..., 0]) & mutual
    ok = ok & ((two[..., 0] < ratio * two[..., 1]) | torch.isinf(two[..., 1]))
    return index, ok


# --------------------------------------------------------------------------------------------------------------
# 5. RANSAC


def _normaliser(pts: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Hartley normalisation ``(P, K, 2), (P, K) -> T (P, 3, 3)``: weighted centroid to 0, mean distance sqrt(2)."""
    tot = w.sum(1).clamp_min(1.0)
    mean = (pts * w[..., None]).sum(1) / tot[:, None]
    dist = ((pts - mean[:, None]).norm(dim=-1) * w).sum(1) / tot
    s = math.sqrt(2.0) / dist.clamp_min(1e-9)
    t = torch.zeros(pts.shape[0], 3, 3, dtype=pts.dtype, device=pts.device)
    t[:, 0, 0], t[:, 1, 1], t[:, 2, 2] = s, s, 1.0
    t[:, :2, 2] = -s[:, None] * mean
    return t


def _apply(t: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Project ``(..., K, 2)`` points by ``(..., 3, 3)`` homographies (non-homogeneous output)."""
    q = pts @ t[..., :2, :2].transpose(-1, -2) + t[..., None, :2, 2]
    z = (pts @ t[..., 2:, :2].transpose(-1, -2)).squeeze(-1) + t[..., 2:, 2]
    z = torch.where(z.abs() > 1e-12, z, torch.full_like(z, 1e-12))
    return q / z[..., None]


def _sample_indices(u: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
    """Four distinct indices in ``[0, count)`` from uniforms ``u (P, I, 4)`` (choice among the remaining ones)."""
    c = count.to(torch.float64)[:, None]
    picks: list[torch.Tensor] = []
    for j in range(4):
        kj = torch.floor(u[..., j] * (c - j).clamp_min(1)).long()
        if picks:
            prev = torch.sort(torch.stack(picks, dim=-1), dim=-1).values
            for i in range(prev.shape[-1]):  # ascending: step over each earlier pick at or below
                kj = kj + (kj >= prev[..., i]).long()
        picks.append(kj)
    return torch.stack(picks, dim=-1)


def _four_point(src: torch.Tensor, dst: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact homographies through 4 correspondences ``(..., 4, 2)`` -> ``(..., 3, 3)``, solvable flag."""
    x, y = src[..., 0], src[..., 1]
    u, v = dst[..., 0], dst[..., 1]
    zero, one = torch.zeros_like(x), torch.ones_like(x)
    r1 = torch.stack([x, y, one, zero, zero, zero, -u * x, -u * y], dim=-1)
    r2 = torch.stack([zero, zero, zero, x, y, one, -v * x, -v * y], dim=-1)
    a = torch.cat([r1, r2], dim=-2)  # (..., 8, 8)
    b = torch.cat([u, v], dim=-1)  # (..., 8)
    sol, info = torch.linalg.solve_ex(a, b.unsqueeze(-1))
    h = torch.cat([sol.squeeze(-1), torch.ones_like(sol[..., :1, 0])], dim=-1).reshape(*src.shape[:-2], 3, 3)
    ok = (info == 0) & torch.isfinite(h).all(dim=(-1, -2))
    return torch.where(ok[..., None, None], h, torch.eye(3, dtype=h.dtype, device=h.device)), ok


def _weighted_dlt(src: torch.Tensor, dst: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Least-squares (algebraic) homographies ``(P, K, 2) x2, weights (P, K) -> (P, 3, 3)``, in normalised
    coordinates (the points are expected Hartley-normalised); ``H[2, 2] = 1``."""
    x, y = src[..., 0], src[..., 1]
    u, v = dst[..., 0], dst[..., 1]
    zero, one = torch.zeros_like(x), torch.ones_like(x)
    r1 = torch.stack([x, y, one, zero, zero, zero, -u * x, -u * y, -u], dim=-1)
    r2 = torch.stack([zero, zero, zero, x, y, one, -v * x, -v * y, -v], dim=-1)
    a = torch.cat([r1, r2], dim=1)  # (P, 2K, 9)
    ww = torch.cat([w, w], dim=1)[..., None]
    m = a.transpose(1, 2) @ (a * ww)  # (P, 9, 9)
    _, vec = torch.linalg.eigh(m)
    h = vec[..., 0].reshape(-1, 3, 3)
    z = h[:, 2:, 2:]
    return h / torch.where(z.abs() > 1e-12, z, torch.full_like(z, 1e-12))


def ransac_homography(
    src: torch.Tensor,
    dst: torch.Tensor,
    valid: torch.Tensor,
    *,
    threshold: float = 1.5,
    iterations: int = 500,
    generator: torch.Generator | int | None = 0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Robust homographies ``dst ~ H src`` from putative matches, batched over pairs of point sets.

    ``(P, K, 2), (P, K, 2), (P, K) -> H (P, 3, 3), inliers (P, K) bool``. Per pair: ``iterations`` minimal samples
    of 4 distinct valid matches (uniform, from ``generator``: the same seed gives the same result; the same draws
    serve every pair, so a pair's result does not depend on the others in the batch), exact 4-point
    homographies in Hartley-normalised coordinates, MSAC score ``sum min(e^2, threshold^2)`` of the transfer error
    ``e = |H src - dst|`` in pixels of ``dst``; the best hypothesis is polished by weighted DLT refits on its
    inliers (``e < threshold``) until the inlier set settles (local optimisation, Chum et al. 2003). Pairs with
    fewer than 4 valid matches get the identity and no inliers. Computed in float64.

    Args:
        src: ``(P, K, 2)`` points ``(x, y)`` in the source (reference) image.
        dst: ``(P, K, 2)`` matching points in the destination (frame) image.
        valid: ``(P, K)`` bool, which matches to use.
        threshold: inlier transfer error in pixels (> 0).
        iterations: hypotheses per pair (>= 1).
        generator: a ``torch.Generator``, an int seed of a fresh CPU generator (default 0), or None (global RNG).

    Returns:
        ``(H, inliers)``, ``H`` float64 with ``H[2, 2] = 1``.

    Raises:
        ShapeError: mismatched shapes. ConfigError: bad arguments.

    References:
        M. A. Fischler and R. C. Bolles, "Random sample consensus", CACM 24(6), 1981; P. H. S. Torr and
        A. Zisserman, "MLESAC", CVIU 78, 2000 (MSAC score); R. Hartley, "In defense of the eight-point algorithm",
        TPAMI 19(6), 1997 (normalisation); O. Chum, J. Matas, J. Kittler, "Locally optimized RANSAC", DAGM 2003.

    Example:
        >>> src = torch.rand(1, 50, 2, dtype=torch.float64) * 100
        >>> true = torch.tensor([[1.01, 0.02, 3.0], [-0.02, 0.99, -2.0], [1e-5, 0.0, 1.0]], dtype=torch.float64)
        >>> dst = src @ true[:2, :2].T + true[:2, 2]
        >>> dst = dst / (src @ true[2, :2] + 1.0)[..., None]
        >>> dst[0, :10] += 40.0  # outliers
        >>> h, inl = ransac_homography(src, dst, torch.ones(1, 50, dtype=torch.bool), iterations=100)
        >>> bool(torch.allclose(h[0], true, atol=1e-6)), int(inl.sum())
        (True, 40)
    """
    for name, t in (("src", src), ("dst", dst), ("valid", valid)):
        check_tensor(t, name)
    thr = check_positive(threshold, "threshold")
    iters = check_int(iterations, "iterations", minimum=1)
    _check_generator(generator)
    if src.dim() != 3 or src.shape[-1] != 2 or dst.shape != src.shape or tuple(valid.shape) != tuple(src.shape[:2]):
        raise ShapeError(
            f"src, dst: expected (P, K, 2) each and valid (P, K), got {tuple(src.shape)}, {tuple(dst.shape)}, "
            f"{tuple(valid.shape)}"
        )
    gen = _make_generator(generator)
    dev = src.device
    p, k = valid.shape
    src64, dst64 = src.to(torch.float64), dst.to(torch.float64)
    wv = valid.to(torch.float64)
    count = valid.sum(1)
    eye = torch.eye(3, dtype=torch.float64, device=dev).expand(p, 3, 3)
    if p == 0 or k < 4:
        return eye.clone(), torch.zeros_like(valid)
    t_src, t_dst = _normaliser(src64, wv), _normaliser(dst64, wv)
    ns, nd = _apply(t_src, src64), _apply(t_dst, dst64)
    inv_dst = torch.linalg.inv(t_dst)
    order = torch.sort((~valid).to(torch.int8), dim=1, stable=True).indices  # valid matches first
    thr2 = thr * thr
    best_cost = torch.full((p,), float("inf"), dtype=torch.float64, device=dev)
    best_h = eye.clone()
    for start in range(0, iters, _BLOCK):
        nb = min(_BLOCK, iters - start)
        # one set of draws serves every pair, so batched results equal per-stack ones
        if gen is not None:
            u = torch.rand((1, nb, 4), generator=gen, device=gen.device, dtype=torch.float64).to(dev)
        else:
            u = torch.rand((1, nb, 4), dtype=torch.float64, device=dev)
        u = u.expand(p, nb, 4)
        pick = order.gather(1, _sample_indices(u, count).reshape(p, nb * 4)).reshape(p, nb, 4)
        s4 = ns.gather(1, pick.reshape(p, -1, 1).expand(-1, -1, 2)).reshape(p, nb, 4, 2)
        d4 = nd.gather(1, pick.reshape(p, -1, 1).expand(-1, -1, 2)).reshape(p, nb, 4, 2)
        hn, ok = _four_point(s4, d4)
        hp = inv_dst[:, None] @ hn @ t_src[:, None]  # (P, nb, 3, 3) in pixels
        err2 = (_apply(hp, src64[:, None]) - dst64[:, None]).pow(2).sum(-1)  # (P, nb, K)
        cost = torch.where(valid[:, None], err2.clamp(max=thr2), torch.zeros_like(err2)).sum(-1)
        cost = torch.where(ok, cost, torch.full_like(cost, float("inf")))
        c_min, i_min = cost.min(dim=1)
        better = c_min < best_cost
        best_cost = torch.where(better, c_min, best_cost)
        best_h = torch.where(better[:, None, None], hp.gather(1, i_min.reshape(p, 1, 1, 1).expand(p, 1, 3, 3))[:, 0],
                             best_h)
    h = best_h
    inl = valid & ((_apply(h, src64) - dst64).pow(2).sum(-1) < thr2)
    for _ in range(_LO_STEPS):
        w = inl.to(torch.float64)
        ts, td = _normaliser(src64, w), _normaliser(dst64, w)
        hn = _weighted_dlt(_apply(ts, src64), _apply(td, dst64), w)
        cand = torch.linalg.inv(td) @ hn @ ts
        cand = cand / cand[:, 2:, 2:]
        new = valid & ((_apply(cand, src64) - dst64).pow(2).sum(-1) < thr2)
        use = (inl.sum(1) >= 4) & torch.isfinite(cand).all(dim=(1, 2)) & (new.sum(1) >= inl.sum(1))
        h = torch.where(use[:, None, None], cand, h)
        inl = torch.where(use[:, None], new, inl)
    # IRLS polish: Cauchy weights of the transfer error down-weight the inliers near the threshold
    for _ in range(_IRLS_STEPS):
        e2 = (_apply(h, src64) - dst64).pow(2).sum(-1)
        w = inl.to(torch.float64) / (1.0 + e2 / (_IRLS_SCALE * thr) ** 2)
        ts, td = _normaliser(src64, w), _normaliser(dst64, w)
        cand = torch.linalg.inv(td) @ _weighted_dlt(_apply(ts, src64), _apply(td, dst64), w) @ ts
        cand = cand / cand[:, 2:, 2:]
        use = (inl.sum(1) >= 4) & torch.isfinite(cand).all(dim=(1, 2))
        h = torch.where(use[:, None, None], cand, h)
    has = count >= 4
    h = torch.where(has[:, None, None], h, eye)
    return h, inl & has[:, None]


# --------------------------------------------------------------------------------------------------------------
# 6. acceptance and the whole estimate


def _corner_std(h: torch.Tensor, src: torch.Tensor, dst: torch.Tensor, inl: torch.Tensor, height: int,
                width: int) -> torch.Tensor:
    """Predicted error (pixels, RMS over the four image corners) of the fit ``(P,)``: the covariance of the 8
    homography parameters from the inliers' transfer residuals (Gauss-Newton, ``sigma^2 (J^T J)^{-1}``, ``sigma``
    at least 0.1 px) propagated to the mapped reference corners. Large for few, clustered or noisy inliers: the
    error of extrapolating the fit to the whole frame. Computed with coordinates scaled by ``1 / max(H, W)``."""
    p_ = inl.shape[0]
    s = 1.0 / max(height, width)
    sc = torch.diag(torch.tensor([s, s, 1.0], dtype=torch.float64, device=h.device))
    hs = sc @ h @ torch.linalg.inv(sc)
    hs = hs / hs[:, 2:, 2:]

    def jac(pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x, y = pts[..., 0], pts[..., 1]
        d = hs[:, None, 2, 0] * x + hs[:, None, 2, 1] * y + 1.0
        u = (hs[:, None, 0, 0] * x + hs[:, None, 0, 1] * y + hs[:, None, 0, 2]) / d
        v = (hs[:, None, 1, 0] * x + hs[:, None, 1, 1] * y + hs[:, None, 1, 2]) / d
        zero, one = torch.zeros_like(x), torch.ones_like(x)
        ju = torch.stack([x, y, one, zero, zero, zero, -u * x, -u * y], dim=-1) / d[..., None]
        jv = torch.stack([zero, zero, zero, x, y, one, -v * x, -v * y], dim=-1) / d[..., None]
        return torch.stack([u, v], dim=-1), torch.cat([ju, jv], dim=-2)  # (P, K, 2), (P, 2K, 8)

    q, j = jac(src * s)
    w = inl.to(torch.float64)
    n_in = w.sum(1)
    res2 = ((q - dst * s).pow(2).sum(-1) * w).sum(1)
    sigma2 = (res2 / (2 * n_in - 8).clamp_min(1.0)).clamp_min((0.1 * s) ** 2)
    ww = torch.cat([w, w], dim=1)[..., None]
    jtj = j.transpose(1, 2) @ (j * ww) + 1e-12 * torch.eye(8, dtype=torch.float64, device=h.device)
    corners = torch.tensor([[0.0, 0.0], [width - 1.0, 0.0], [width - 1.0, height - 1.0], [0.0, height - 1.0]],
                           dtype=torch.float64, device=h.device) * s
    _, jc = jac(corners.expand(p_, 4, 2))  # (P, 8, 8)
    cov = torch.linalg.solve_ex(jtj, jc.transpose(1, 2))[0]  # (J^T J)^{-1} Jc^T
    var = (jc * cov.transpose(1, 2)).sum(-1)  # diag(Jc (J^T J)^{-1} Jc^T), (P, 8)
    std = (sigma2[:, None] * var.clamp_min(0)).sum(-1).div(4).sqrt() / s
    return torch.where((n_in > 4) & torch.isfinite(std), std, torch.full_like(std, float("inf")))


def _plausible(h: torch.Tensor, src: torch.Tensor, dst: torch.Tensor, inl: torch.Tensor, height: int, width: int,
               min_inliers: int, max_corner_error: float) -> torch.Tensor:
    """Which fits to accept ``(P,)``: enough inliers, spread out, a small predicted corner error, a convex mapped
    image of plausible area."""
    n_in = inl.sum(1)
    w = inl.to(torch.float64)
    tot = w.sum(1).clamp_min(1.0)
    mean = (src * w[..., None]).sum(1) / tot[:, None]
    dev = (src - mean[:, None]) * w[..., None]
    cov = dev.transpose(1, 2) @ (src - mean[:, None]) / tot[:, None, None]
    spread = torch.linalg.eigvalsh(cov)[:, 0].clamp_min(0).sqrt()
    corners = torch.tensor([[0.0, 0.0], [width - 1.0, 0.0], [width - 1.0, height - 1.0], [0.0, height - 1.0]],
                           dtype=torch.float64, device=h.device)
    z = h[:, 2:3, :2] @ corners.T + h[:, 2:3, 2:3]  # (P, 1, 4): all in front of the camera
    q = _apply(h, corners.expand(h.shape[0], 4, 2))
    e = q.roll(-1, dims=1) - q
    cross = e[..., 0] * e.roll(-1, dims=1)[..., 1] - e[..., 1] * e.roll(-1, dims=1)[..., 0]
    convex = (cross > 0).all(1) | (cross < 0).all(1)
    area = 0.5 * (q[..., 0] * q.roll(-1, dims=1)[..., 1] - q.roll(-1, dims=1)[..., 0] * q[..., 1]).sum(1).abs()
    ratio = area / ((width - 1.0) * (height - 1.0))
    std = _corner_std(h, src, dst, inl, height, width)
    return ((n_in >= min_inliers) & (std <= max_corner_error) & (spread >= _MIN_SPREAD * min(height, width))
            & torch.isfinite(h).all(dim=(1, 2))
            & (z > 0).all(dim=(1, 2)) & convex & (ratio <= _MAX_AREA) & (ratio >= 1.0 / _MAX_AREA))


def _unclipped(images: torch.Tensor) -> torch.Tensor:
    """``(B, N, C, H, W) -> (B, N, 1, H, W)``: False within ``_CLIP_RADIUS`` px of a clipped pixel (a value within
    half an 8-bit step of 0 or 1 in any channel): clipping contours are exposure-dependent edges, not scene corners."""
    b, n, _, h, w = images.shape
    tol = 0.5 / 255
    clipped = ((images >= 1.0 - tol) | (images <= tol)).any(dim=2).reshape(b * n, 1, h, w).to(torch.float32)
    region = F.avg_pool2d(clipped, 3, stride=1, padding=1, count_include_pad=False) > 0.5  # not isolated noise
    r = _CLIP_RADIUS
    near = F.max_pool2d(region.to(torch.float32), 2 * r + 1, stride=1, padding=r) > 0.5
    return ~near.reshape(b, n, 1, h, w)


def _check_args(reference, normalise, detector, max_features, patch_size, ratio, ransac_threshold,
                ransac_iterations, min_inliers, max_corner_error, pairs, fallback, generator) -> None:
    if reference is not None and (isinstance(reference, bool) or not isinstance(reference, int)):
        raise ConfigError(f"reference: expected an int frame index or None, got {reference!r}")
    check_choice(normalise, "normalise", HOMOGRAPHY_NORMALISATIONS)
    check_choice(detector, "detector", HOMOGRAPHY_DETECTORS)
    check_int(max_features, "max_features", minimum=4)
    check_int(patch_size, "patch_size", minimum=8)
    if check_probability(ratio, "ratio") == 0:
        raise ConfigError(f"ratio: expected a number in (0, 1], got {ratio!r}")
    check_positive(ransac_threshold, "ransac_threshold")
    check_int(ransac_iterations, "ransac_iterations", minimum=1)
    check_int(min_inliers, "min_inliers", minimum=4)
    check_positive(max_corner_error, "max_corner_error")
    check_choice(pairs, "pairs", HOMOGRAPHY_PAIRS)
    check_choice(fallback, "fallback", HOMOGRAPHY_FALLBACKS)
    _check_generator(generator)


def estimate_homography(
    images: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    reference: int | None = None,
    normalise: str = "imf",
    detector: str = "harris",
    max_features: int = 1000,
    patch_size: int = 32,
    ratio: float = 0.85,
    ransac_threshold: float = 1.5,
    ransac_iterations: int = 500,
    min_inliers: int = 16,
    max_corner_error: float = 1.5,
    pairs: str = "neighbour",
    fallback: str = "mtb",
    generator: torch.Generator | int | None = 0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Homography of every frame to the reference from features on exposure-normalised frames, with a quality.

    ``(B, N, C, H, W)[, mask (B, N, 1, H, W)] -> homography (B, N, 3, 3), quality (B, N)``. ``homography[b, n]`` maps
    reference pixel coordinates to frame ``n``'s (DESIGN.md), so :func:`~torchhdr.align.warp_homography` brings
    every frame onto the reference grid. Each frame is matched with a partner: its neighbour towards the reference
    (``pairs="neighbour"``, default: 1-2 stops apart in a bracket, so both frames share most of their well-exposed
    area; the homographies compose along the chain, ``H_ref->n = H_partner->n H_ref->partner``) or the reference
    itself (``"reference"``). All pairs of all stacks run at once through the steps of the module docstring: frame
    ``n`` mapped to its partner's exposure by its IMF, corners away from clipped regions, upright SIFT descriptors,
    mutual ratio-test matches, RANSAC with local optimisation and an IRLS polish.

    A pair's fit is accepted when it has at least ``min_inliers`` inliers, their spread along the weakest direction
    is at least 4 % of ``min(H, W)`` (no collinear or clustered sets), the PREDICTED error at the image corners
    (the parameter covariance from the inliers' residuals propagated to the four mapped corners, RMS) is at most
    ``max_corner_error`` pixels, and the image maps to a convex quadrilateral in front of the camera whose area is
    within a factor 2 of the image's. Then ``quality`` is the inlier ratio of the matches, in (0, 1] (the minimum
    along a chain). Otherwise (featureless, flat, mostly clipped or unrelated frames, too few or clustered matches)
    the frame, and every frame chained on it, falls back to its MTB translation (``fallback="mtb"``:
    :func:`~torchhdr.align.mtb_shift` with the same reference and pairs, ``H = [[1, 0, -dx], [0, 1, -dy],
    [0, 0, 1]]``) or to the identity (``"identity"``), and ``quality`` is 0: a 0 always means "not a feature fit,
    check this frame". The reference frame gets the identity and quality 1.

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1], frames in any exposure order; or uint8 codes
            ``z = 255 x`` (8-bit frames as read: taken as the float32 frames ``z / 255``, the same result).
        mask: optional bool ``(B, N, 1, H, W)``, True = valid pixel of each frame (e.g. static): corners only where
            valid; also passed to the IMF estimate.
        reference: reference frame (negative counts from the end); ``None`` = middle frame ``N // 2``.
        normalise: exposure normalisation, see :func:`homography_grey`.
        detector: corner response, ``"harris"`` or ``"gftt"`` (Shi-Tomasi).
        max_features: corner slots per frame (``K``, >= 4).
        patch_size: SIFT patch side in pixels (>= 8); corners stay half a patch from the edges.
        ratio: Lowe's ratio test, in (0, 1].
        ransac_threshold: inlier transfer error in pixels (> 0).
        ransac_iterations: RANSAC hypotheses per frame (>= 1).
        min_inliers: inliers needed to accept a fit (>= 4).
        max_corner_error: largest accepted predicted corner error in pixels (> 0).
        pairs: ``"neighbour"`` (chained) or ``"reference"``.
        fallback: ``"mtb"`` or ``"identity"``, for frames whose fit is rejected.
        generator: RANSAC draws: a ``torch.Generator``, an int seed of a fresh CPU generator (default 0:
            reproducible), or None (torch's global generator).

    Returns:
        ``(homography, quality)``: ``(B, N, 3, 3)`` with ``H[2, 2] = 1`` and ``(B, N)`` in [0, 1], dtype and device
        of ``images``.

    Raises:
        ShapeError / DTypeError / ValueRangeError: bad stack or mask.
        DeviceError: mask on another device.
        ConfigError: bad arguments.

    References:
        A. Tomaszewska and R. Mantiuk, "Image registration for multi-exposure high dynamic range image
        acquisition", WSCG 2007 (seed 002, section 3.4.1); D. G. Lowe, IJCV 2004; J. Shi and C. Tomasi, "Good
        features to track", CVPR 1994; C. Harris and M. Stephens, "A combined corner and edge detector", AVC 1988;
        M. A. Fischler and R. C. Bolles, CACM 1981; G. Ward, JGT 2003 (fallback).

    Example:
        >>> from torchhdr.testing import synthetic_stack
        >>> s = synthetic_stack(height=96, width=128, frames=3, stops=1.0, shifts=[[4, -3], [0, 0], [-2, 5]])
        >>> hom, quality = estimate_homography(s.images)
        >>> hom[0, :, :2, 2].round().tolist()
        [[-4.0, 3.0], [0.0, 0.0], [2.0, -5.0]]
        >>> bool((quality > 0.5).all())
        True
    """
    images = codes_to_float(images)  # uint8 codes: the float32 frames z / 255
    _check_stack_mask(images, mask)
    _check_args(reference, normalise, detector, max_features, patch_size, ratio, ransac_threshold,
                ransac_iterations, min_inliers, max_corner_error, pairs, fallback, generator)
    b, n, c, h, w = images.shape
    ref = _resolve_reference(reference, n)
    dev, dt = images.device, images.dtype
    hom = torch.eye(3, dtype=torch.float64, device=dev).expand(b, n, 3, 3).clone()
    quality = torch.zeros(b, n, dtype=torch.float64, device=dev)
    quality[:, ref] = 1.0
    others = [i for i in range(n) if i != ref]
    if not others or b == 0:
        return hom.to(dt), quality.to(dt)
    if pairs == "reference":
        partner = {i: ref for i in others}
    else:  # each frame against its neighbour towards the reference; homographies compose along the chain
        partner = {i: (i + 1 if i < ref else i - 1) for i in others}
    m = len(others)
    gen = _make_generator(generator)
    # pair stacks (frame n, partner): frame n normalised to its partner's exposure, all pairs at once
    idx = torch.tensor([[i, partner[i]] for i in others], device=dev).reshape(-1)
    pair_img = images.index_select(1, idx).reshape(b * m, 2, c, h, w)
    pair_mask = None if mask is None else mask.expand(b, n, 1, h, w).index_select(1, idx).reshape(b * m, 2, 1, h, w)
    grey = homography_grey(pair_img, pair_mask, reference=1, normalise=normalise, generator=gen)
    usable = _unclipped(pair_img)
    if pair_mask is not None:
        usable = usable & pair_mask
    flat = grey.reshape(b * m * 2, 1, h, w)
    kp, ok = detect_corners(flat, usable.reshape(b * m * 2, 1, h, w), detector=detector,
                            max_features=max_features, border=_border(patch_size))
    desc = corner_descriptors(flat, kp, patch_size=patch_size)
    k = kp.shape[1]
    kp, ok, desc = kp.reshape(b * m, 2, k, 2), ok.reshape(b * m, 2, k), desc.reshape(b * m, 2, k, -1)
    index, matched = match_descriptors(desc[:, 0], ok[:, 0], desc[:, 1], ok[:, 1], ratio=ratio)
    src = kp[:, 1].gather(1, index[..., None].expand(-1, -1, 2))  # partner points of the matches
    fit, inl = ransac_homography(src, kp[:, 0], matched, threshold=ransac_threshold, iterations=ransac_iterations,
                                 generator=gen)  # partner coords -> frame n coords
    accept = _plausible(fit, src, kp[:, 0], inl, h, w, min_inliers, max_corner_error)
    q = inl.sum(1).to(torch.float64) / matched.sum(1).clamp_min(1).to(torch.float64)
    q = torch.where(accept, q, torch.zeros_like(q)).reshape(b, m)
    fit, accept = fit.reshape(b, m, 3, 3), accept.reshape(b, m)
    # compose along the chains, nearest frames first: H_ref->n = H_partner->n @ H_ref->partner
    ok_chain = torch.ones(b, n, dtype=torch.bool, device=dev)
    for j in sorted(range(m), key=lambda jj: abs(others[jj] - ref)):
        i, pi = others[j], partner[others[j]]
        hij = fit[:, j] @ hom[:, pi]
        hom[:, i] = hij / hij[:, 2:, 2:]
        ok_chain[:, i] = accept[:, j] & ok_chain[:, pi]
        quality[:, i] = torch.where(ok_chain[:, i], torch.minimum(q[:, j], quality[:, pi]), torch.zeros_like(q[:, j]))
    fb = torch.eye(3, dtype=torch.float64, device=dev).expand(b, n, 3, 3)
    if fallback == "mtb" and not bool(ok_chain.all()):
        shifts, _ = mtb_shift(images, reference=ref, pairs=pairs)
        fb = fb.clone()
        fb[..., :2, 2] = -shifts.to(torch.float64)
    hom = torch.where(ok_chain[..., None, None], hom, fb)
    return hom.to(dt), quality.to(dt)


def align_homography(
    images: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    reference: int | None = None,
    normalise: str = "imf",
    detector: str = "harris",
    max_features: int = 1000,
    patch_size: int = 32,
    ratio: float = 0.85,
    ransac_threshold: float = 1.5,
    ransac_iterations: int = 500,
    min_inliers: int = 16,
    max_corner_error: float = 1.5,
    pairs: str = "neighbour",
    fallback: str = "mtb",
    generator: torch.Generator | int | None = 0,
) -> torch.Tensor:
    """Homographies that align every frame with the reference (Tomaszewska & Mantiuk 2007), MTB fall-back.

    ``(B, N, C, H, W)[, mask (B, N, 1, H, W)] -> (B, N, 3, 3)``: :func:`estimate_homography` without the quality
    (use that function to see which frames fell back). ``homography[b, n]`` maps reference pixel coordinates to
    frame ``n``'s; warp with :func:`~torchhdr.align.warp_homography` (pipeline: ``align.warp`` with
    ``transform: homography``).

    Args:
        images: exposure stack ``(B, N, C, H, W)`` in [0, 1], or uint8 codes (see :func:`estimate_homography`).
        mask: optional bool ``(B, N, 1, H, W)``, True = valid.
        reference, normalise, detector, max_features, patch_size, ratio, ransac_threshold, ransac_iterations,
            min_inliers, max_corner_error, pairs, fallback, generator: see :func:`estimate_homography`.

    Returns:
        homography ``(B, N, 3, 3)``, dtype (float32 for uint8 codes) and device of ``images`` (reference:
        identity).

    Raises:
        See :func:`estimate_homography`.

    References:
        A. Tomaszewska and R. Mantiuk, WSCG 2007 (seed 002, section 3.4.1).

    Example:
        >>> from torchhdr.testing import synthetic_stack
        >>> s = synthetic_stack(height=96, width=128, frames=3, stops=1.0, shifts=[[4, -3], [0, 0], [-2, 5]])
        >>> align_homography(s.images).shape
        torch.Size([1, 3, 3, 3])
    """
    return estimate_homography(
        images, mask, reference=reference, normalise=normalise, detector=detector, max_features=max_features,
        patch_size=patch_size, ratio=ratio, ransac_threshold=ransac_threshold, ransac_iterations=ransac_iterations,
        min_inliers=min_inliers, max_corner_error=max_corner_error, pairs=pairs, fallback=fallback, generator=generator,
    )[0]


@register_op(
    "align.homography",
    inputs=("images",),
    optional_inputs=("mask",),
    outputs=("homography",),
    function=align_homography,
    differentiable=False,
    compilable=False,
    deterministic=True,
    codes=True,
)
class AlignHomography(HDROp):
    """Feature-based homography alignment on exposure-normalised frames (Tomaszewska & Mantiuk 2007).

    ``(B, N, C, H, W)[, mask] -> (B, N, 3, 3)``; see :func:`align_homography` / :func:`estimate_homography` for
    the arguments and the MTB fall-back.

    Example:
        >>> op = AlignHomography(max_features=200, ransac_iterations=100)
        >>> op(torch.rand(1, 3, 3, 64, 64)).shape
        torch.Size([1, 3, 3, 3])
    """

    def __init__(
        self,
        *,
        reference: int | None = None,
        normalise: str = "imf",
        detector: str = "harris",
        max_features: int = 1000,
        patch_size: int = 32,
        ratio: float = 0.85,
        ransac_threshold: float = 1.5,
        ransac_iterations: int = 500,
        min_inliers: int = 16,
        max_corner_error: float = 1.5,
        pairs: str = "neighbour",
        fallback: str = "mtb",
        generator: torch.Generator | int | None = 0,
    ) -> None:
        super().__init__()
        _check_args(reference, normalise, detector, max_features, patch_size, ratio, ransac_threshold,
                    ransac_iterations, min_inliers, max_corner_error, pairs, fallback, generator)
        self._store_config(
            reference=reference, normalise=normalise, detector=detector, max_features=max_features,
            patch_size=patch_size, ratio=ratio, ransac_threshold=ransac_threshold,
            ransac_iterations=ransac_iterations, min_inliers=min_inliers, max_corner_error=max_corner_error,
            pairs=pairs, fallback=fallback, generator=generator,
        )

    def forward(self, images: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return align_homography(images, mask, **self.get_config())
