"""Flow refinement inside the coarse-to-fine solver: the weighted non-local median of Sun, Roth & Black 2010.

Classic variational flow with TV smoothness lets the flow of a foreground object bleed into the background around
it (a "halo"), and cannot recover background next to an occluding edge, whose flow was inherited from the blurred
coarse levels. Sun et al. (2010, 2014) fix both with a weighted median filter of the flow applied after each warp:
the new flow at ``p`` is the weighted median of the flows in a window around ``p``, with weights

    w(p, q) = exp(-|p - q|^2 / (2 sigma_s^2) - |I(p) - I(q)|^2 / (2 sigma_c^2)) o(q)

(``I``: the reference image, here its colour in [0, 1] averaged over channels of the squared difference; ``o``:
visibility in [0, 1], low where the pixel is probably occluded), so a pixel takes the flow of the similar-coloured,
visible pixels of its surroundings. The median of a window of ``K`` flows with weights ``w_k`` is the value ``f_j``
of the sorted samples where the cumulative weight first reaches half the total.

Visibility (Sun et al. 2010, eq. 9): ``o = exp(-d^2 / (2 sigma_d^2) - e^2 / (2 sigma_e^2))`` with ``d`` the negative
part of the flow divergence (pixels of the reference that converge onto one source point are occluded there) and
``e`` the residual of the warped (re-exposed) source against the reference.

Everything is vectorised: the filter is evaluated on a set of selected pixels (those whose flow varies within the
window: elsewhere the median is the flow itself up to noise) in chunks of pixels, with the ``K`` window samples
gathered by index, sorted along ``K`` and selected with a cumulative sum.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["flow_visibility", "weighted_median_flow"]

_CHUNK = 1 << 15
_TINY = 1e-30


def flow_visibility(flow: torch.Tensor, residual: torch.Tensor | None = None, *, sigma_div: float = 0.3,
                    sigma_res: float = 0.1) -> torch.Tensor:
    """Soft visibility ``o`` in [0, 1] of the reference pixels (Sun, Roth & Black 2010, eq. 9).

    ``(B, 2, H, W)[, (B, 1, H, W)] -> (B, 1, H, W)``: ``exp(-min(div w, 0)^2 / (2 sigma_div^2) - e^2 /
    (2 sigma_res^2))`` with central-difference divergence; ``residual`` (e.g. the mean absolute difference of the
    warped source and the reference) is optional.

    References:
        D. Sun, S. Roth and M. J. Black, "Secrets of optical flow estimation and their principles", CVPR 2010.

    Example:
        >>> f = torch.zeros(1, 2, 1, 6); f[0, 0, 0, :3] = 2.0  # flow converging between x = 2 and x = 3
        >>> [round(x, 2) for x in flow_visibility(f)[0, 0, 0].tolist()]
        [1.0, 1.0, 0.0, 0.0, 1.0, 1.0]
    """
    u, v = flow[:, :1], flow[:, 1:]
    pu = F.pad(u, (1, 1, 0, 0), mode="replicate")
    pv = F.pad(v, (0, 0, 1, 1), mode="replicate")
    ux = 0.5 * (pu[..., :, 2:] - pu[..., :, :-2])
    vy = 0.5 * (pv[..., 2:, :] - pv[..., :-2, :])
    d = (ux + vy).clamp(max=0.0)
    expo = d * d / (2.0 * sigma_div**2)
    if residual is not None:
        expo = expo + residual * residual / (2.0 * sigma_res**2)
    return torch.exp(-expo)


def weighted_median_flow(flow: torch.Tensor, guide: torch.Tensor, *, size: int = 7, dilation: int = 1,
                         sigma_space: float = 7.0, sigma_color: float = 0.05,
                         visibility: torch.Tensor | None = None,
                         select: torch.Tensor | None = None) -> torch.Tensor:
    """Weighted non-local median of a flow field (Sun, Roth & Black 2010), guided by the reference image.

    ``(B, 2, H, W), (B, C, H, W) -> (B, 2, H, W)``. Each flow component at ``p`` becomes the weighted median of the
    ``size x size`` window (sample spacing ``dilation`` pixels) with weights ``exp(-|p - q|^2 / (2 sigma_space^2)
    - mean_c (I_c(p) - I_c(q))^2 / (2 sigma_color^2)) visibility(q)``; pixels outside the image do not vote.
    Only pixels where ``select`` (``(B, 1, H, W)`` bool) is True are filtered (all when None).

    Args:
        flow: ``(B, 2, H, W)`` flow.
        guide: ``(B, C, H, W)`` reference image.
        size: odd window size (samples per side).
        dilation: spacing of the samples in pixels (>= 1): the window spans ``dilation (size - 1) + 1`` pixels.
        sigma_space: spatial sigma in pixels.
        sigma_color: colour sigma in guide units.
        visibility: optional ``(B, 1, H, W)`` weights in [0, 1] of the voting pixels (:func:`flow_visibility`).
        select: optional ``(B, 1, H, W)`` bool mask of the pixels to filter.

    Returns:
        the filtered flow ``(B, 2, H, W)`` (a new tensor).

    References:
        D. Sun, S. Roth and M. J. Black, "Secrets of optical flow estimation and their principles", CVPR 2010;
        "A quantitative analysis of current practices in optical flow estimation and the principles behind
        them", IJCV 106(2), 2014 (weighted non-local median, Classic+NL).

    Example:
        >>> guide = torch.zeros(1, 1, 1, 8); guide[..., 4:] = 1.0  # an image edge between x = 3 and x = 4
        >>> f = torch.zeros(1, 2, 1, 8); f[0, 0, 0, 3:] = 5.0  # the flow edge bled 1 px into the dark side
        >>> weighted_median_flow(f, guide, size=5, sigma_color=0.1)[0, 0, 0].tolist()
        [0.0, 0.0, 0.0, 0.0, 5.0, 5.0, 5.0, 5.0]
    """
    b, _, h, w = flow.shape
    c = guide.shape[1]
    r = (size // 2) * dilation
    hp, wp = h + 2 * r, w + 2 * r
    vis = torch.ones(b, 1, h, w, dtype=flow.dtype, device=flow.device) if visibility is None else visibility
    # one padded array: flow (2), guide (C), voting weight (1; 0 outside the image)
    stack = torch.cat([flow, guide.to(flow.dtype), vis.to(flow.dtype)], dim=1)
    padded = F.pad(stack, (r, r, r, r))  # zeros: the voting weight of outside pixels is 0
    flat = padded.permute(1, 0, 2, 3).reshape(c + 3, b * hp * wp)
    ks = torch.arange(size, device=flow.device) * dilation - r
    dy, dx = torch.meshgrid(ks, ks, indexing="ij")
    offsets = (dy * wp + dx).reshape(-1)  # (K,)
    spatial = torch.exp(-(dy * dy + dx * dx).reshape(1, -1).to(flow.dtype) / (2.0 * sigma_space**2))  # (1, K)
    if select is None:
        select = torch.ones(b, 1, h, w, dtype=torch.bool, device=flow.device)
    sel = select.reshape(b, h, w).nonzero()  # (M, 3): b, y, x
    if sel.shape[0] == 0:
        out = flow.clone()
        return out
    base = sel[:, 0] * (hp * wp) + (sel[:, 1] + r) * wp + (sel[:, 2] + r)
    results = []
    inv2c = 1.0 / (2.0 * sigma_color**2 * c)
    for start in range(0, base.shape[0], _CHUNK):
        bb = base[start : start + _CHUNK]
        idx = bb[:, None] + offsets[None, :]  # (m, K)
        g = flat[2 : 2 + c]
        diff = g[:, idx] - g[:, bb].unsqueeze(-1)  # (C, m, K)
        wgt = torch.exp(-(diff * diff).sum(0) * inv2c) * spatial * flat[2 + c][idx]  # (m, K)
        sv, order = flat[:2][:, idx].sort(dim=-1)  # (2, m, K)
        cum = wgt.unsqueeze(0).expand(2, -1, -1).gather(-1, order).cumsum(-1)
        half = 0.5 * cum[..., -1:]
        pos = (cum < half).sum(-1, keepdim=True).clamp(max=sv.shape[-1] - 1)
        centre_flow = flat[:2, bb]
        # no voter (all weights zero): keep the flow
        results.append(torch.where(half[..., 0] > _TINY, sv.gather(-1, pos)[..., 0], centre_flow))  # (2, m)
    med = torch.cat(results, dim=1)
    lin = sel[:, 0] * (h * w) + sel[:, 1] * w + sel[:, 2]
    out_flat = flow.permute(1, 0, 2, 3).reshape(2, b * h * w).clone()
    out_flat[:, lin] = med
    return out_flat.reshape(2, b, h, w).permute(1, 0, 2, 3).contiguous()


def _window_max(x: torch.Tensor, size: int, dim: int) -> torch.Tensor:
    """Maximum over the ``size`` (odd) positions centred on each one along ``dim`` (-inf outside): the result of
    ``max_pool1d`` by doubling (maxima over 2, 4, 8, ... positions, then two overlapping ones), a few elementwise
    maxima whatever the size."""
    r = size // 2
    n = x.shape[dim]
    pad = [0, 0] * (x.dim() - 1 - dim % x.dim()) + [r, r]
    m = F.pad(x, pad, value=float("-inf"))  # position i of m: x[i - r]
    span = 1
    while 2 * span <= size:
        m = torch.maximum(m.narrow(dim, 0, m.shape[dim] - span), m.narrow(dim, span, m.shape[dim] - span))
        span *= 2
    return torch.maximum(m.narrow(dim, 0, n), m.narrow(dim, size - span, n))


def flow_edges(flow: torch.Tensor, size: int, threshold: float) -> torch.Tensor:
    """``(B, 2, H, W) -> (B, 1, H, W)`` bool: pixels whose window of ``size x size`` pixels (odd; clipped at the
    borders) holds flows differing by more than ``threshold`` pixels in either component (where a median can change
    the flow). Exact separable window maxima of the flow and of its negation together (the result of square
    ``max_pool2d`` windows at a few elementwise maxima per pixel).

    Example:
        >>> f = torch.zeros(1, 2, 1, 7); f[0, 0, 0, 4:] = 3.0
        >>> flow_edges(f, 3, 1.0)[0, 0, 0].tolist()
        [False, False, False, True, True, False, False]
    """
    both = torch.cat([flow, -flow], dim=1)
    m = _window_max(_window_max(both, size, -1), size, -2)
    c = flow.shape[1]
    return ((m[:, :c] + m[:, c:]) > threshold).any(dim=1, keepdim=True)
