"""Bidirectional similarity energy (Simakov et al. 2008; seed 002 eq. 3.45).

``BDS(T | S) = 1/|S| sum_{P in S} min_{Q in T} d(P, Q) + 1/|T| sum_{Q in T} min_{P in S} d(Q, P)``: the first
(completeness) term asks that every source patch appear in the target, the second (coherence) that every target
patch come from the source. The minima are approximated by nearest-neighbour fields: ``nnf_t2s`` from
``patchmatch_search(target, sources)`` and ``nnf_s2t`` from ``patchmatch_search(source, target)`` per source.
``d`` is the patch SSD of :func:`torchhdr.patchmatch.patch_cost`, recomputed from the images given (so the energy is
that of the current target, e.g. after a vote). With several sources, ``S`` is their union (all their patches).
"""

from __future__ import annotations

import torch

from ..core.checks import check_positive, check_tensor
from ..core.errors import ShapeError
from .search import _as_sources, _check_patch_size, _check_target, patch_cost

__all__ = ["bds_energy"]


def bds_energy(target: torch.Tensor, sources: torch.Tensor, nnf_t2s: torch.Tensor, nnf_s2t: torch.Tensor,
               index_t2s: torch.Tensor | None = None, *, patch_size: int = 7, coherence: float = 1.0,
               completeness: float = 1.0) -> torch.Tensor:
    """Bidirectional similarity of a target and its source(s) under given NNFs, per batch item.

    ``(B, C, H, W), (B, [S,] C, H', W'), nnf_t2s (B, 2, H, W), nnf_s2t (B, [S,] 2, H', W') -> (B,)``:
    ``completeness * mean_{s} d(S(s), T(s + nnf_s2t(s))) + coherence * mean_{q} d(T(q), S(q + nnf_t2s(q)))``,
    the means over all source pixels (of all sources) and all target pixels (eq. 3.45 with weights 1, 1).

    Args:
        target: ``(B, C, H, W)`` float.
        sources: ``(B, C, H', W')`` or ``(B, S, C, H', W')`` float.
        nnf_t2s: target -> source offsets ``(B, 2, H, W)`` long.
        nnf_s2t: source -> target offsets ``(B, 2, H', W')`` or ``(B, S, 2, H', W')`` long.
        index_t2s: source index of ``nnf_t2s`` ``(B, 1, H, W)`` long (stack of sources).
        patch_size: odd patch side.
        coherence / completeness: weights of the two terms (>= 0).

    Returns:
        energy ``(B,)`` in the target's dtype (0 when target and source are identical under identity NNFs).

    Raises:
        ShapeError / DTypeError / ValueRangeError / ConfigError: bad inputs.

    References:
        D. Simakov, Y. Caspi, E. Shechtman and M. Irani, "Summarizing visual data using bidirectional
        similarity", CVPR 2008; P. Sen et al., "Robust patch-based HDR reconstruction of dynamic scenes", ACM TOG
        31(6), 2012; seed 002 eq. 3.45.

    Example:
        >>> x = torch.rand(2, 3, 12, 12)
        >>> z = torch.zeros(2, 2, 12, 12, dtype=torch.long)
        >>> bds_energy(x, x, z, z, patch_size=3).tolist()
        [0.0, 0.0]
    """
    p = _check_patch_size(patch_size)
    a = check_positive(coherence, "coherence", allow_zero=True)
    c_w = check_positive(completeness, "completeness", allow_zero=True)
    _check_target(target)
    b, c, h, w = target.shape
    src, multi = _as_sources(sources, b, c)
    n_src, hs, ws = src.shape[1], src.shape[-2], src.shape[-1]
    check_tensor(nnf_s2t, "nnf_s2t")
    want = (b, n_src, 2, hs, ws) if multi else (b, 2, hs, ws)
    if tuple(nnf_s2t.shape) != want:
        raise ShapeError(f"nnf_s2t: expected shape {want}, got {tuple(nnf_s2t.shape)}")
    coh = patch_cost(target, src if multi else src[:, 0], nnf_t2s, index_t2s, patch_size=p)  # (B, 1, H, W)
    rev = nnf_s2t if multi else nnf_s2t.unsqueeze(1)
    tgt_rep = target.unsqueeze(1).expand(b, n_src, c, h, w).reshape(b * n_src, c, h, w)
    comp = patch_cost(src.reshape(b * n_src, c, hs, ws), tgt_rep, rev.reshape(b * n_src, 2, hs, ws), patch_size=p)
    comp = comp.reshape(b, -1).mean(1) if comp.numel() else comp.new_zeros(b)
    coh = coh.reshape(b, -1).mean(1) if coh.numel() else coh.new_zeros(b)
    return (c_w * comp + a * coh).to(target.dtype)
