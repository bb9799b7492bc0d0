"""Patch voting: rebuild a target from the source patches its nearest-neighbour fields point to.

Coherence voting (Wexler et al. 2007; Simakov et al. 2008): target pixel ``q`` lies in the ``P^2`` target patches
centred at ``p = q - d`` (``d in [-r, r]^2``); patch ``p`` matches the source patch centred at ``p + offset(p)``
and proposes for ``q`` the source value at ``q + offset(p)``. The vote is the weighted mean of these proposals.

Completeness voting: the reverse NNF (source -> target, from ``patchmatch_search(source, target)``) maps source
patch ``s`` to target centre ``t = s + offset(s)``; every source patch splats its pixels into the target there
(``S(s + d)`` onto ``t + d``), so that all source content appears somewhere in the target.

Bidirectional voting (Simakov et al. 2008, seed 002 eq. 3.45) normalises each term by its number of patches:
``T(q) = (a_coh / N_T sum_coh w S + a_comp / N_S sum_comp w S) / (a_coh / N_T sum_coh w + a_comp / N_S sum_comp w)``
with ``N_T = H W`` target patches and ``N_S`` the number of source patches (all sources), and coherence /
completeness weights ``a`` (0.7 / 0.3 in Sen et al. 2012).

Reads outside a source (possible only for offsets that :func:`patchmatch_search` never returns) and target pixels
outside the target carry no weight; a target pixel that receives no vote is 0.
"""

from __future__ import annotations

import torch

from ..core.checks import (
    check_float,
    check_positive,
    check_same_device,
    check_tensor,
    check_values,
)
from ..core.errors import ConfigError, DTypeError, ShapeError
from ..core.registry import HDROp, register_op
from .search import _as_sources, _check_patch_size

__all__ = [
    "PatchMatchVote",
    "coherence_sums",
    "completeness_sums",
    "patchmatch_vote",
    "patchmatch_vote_completeness",
    "vote_bds",
]


def _work_dtype(dtype: torch.dtype) -> torch.dtype:
    """Votes accumulate in float64: sums of up to P^2 float32 values are then exact, so the identity NNF returns a
    float32 source bit for bit."""
    return torch.float64


def _check_offsets(offsets: object, shape: tuple[int, ...], name: str) -> torch.Tensor:
    check_tensor(offsets, name)
    if offsets.dtype != torch.long:
        raise DTypeError(f"{name}: expected a long (int64) tensor of (dx, dy) pixel offsets, got {offsets.dtype}")
    if tuple(offsets.shape) != shape:
        raise ShapeError(f"{name}: expected shape {shape}, got {tuple(offsets.shape)}")
    return offsets


def _check_patch_weights(weights: torch.Tensor | None, shape: tuple[int, ...], name: str) -> torch.Tensor | None:
    if weights is None:
        return None
    check_float(weights, name)
    if weights.dim() != len(shape) or weights.shape[0] not in (1, shape[0]) or tuple(weights.shape[1:]) != shape[1:]:
        raise ShapeError(f"{name}: expected shape {shape}, got {tuple(weights.shape)}")
    check_values(weights, name, 0.0)
    return weights


def coherence_sums(sources: torch.Tensor, offsets: torch.Tensor, index: torch.Tensor | None = None,
                   weights: torch.Tensor | None = None, *, patch_size: int = 7) -> tuple[torch.Tensor, torch.Tensor]:
    """Numerator and denominator of coherence voting: ``(sum_p w(p) S(q + offset(p)), sum_p w(p))``.

    ``(B, [S,] C, H', W'), (B, 2, H, W)[, index (B, 1, H, W), weights (B, 1, H, W)] -> (B, C, H, W), (B, 1, H, W)``
    in float64. See :func:`patchmatch_vote`.

    Example:
        >>> x = torch.rand(1, 3, 8, 8)
        >>> num, den = coherence_sums(x, torch.zeros(1, 2, 8, 8, dtype=torch.long), patch_size=3)
        >>> den[0, 0, 0, 0].item(), den[0, 0, 4, 4].item()
        (4.0, 9.0)
    """
    p = _check_patch_size(patch_size)
    check_float(sources, "sources")
    if sources.dim() not in (4, 5):
        raise ShapeError(f"sources: expected (B, C, H', W') or (B, S, C, H', W'), got shape {tuple(sources.shape)}")
    b, c = sources.shape[0], sources.shape[-3]
    src, _multi = _as_sources(sources, b, c)
    check_tensor(offsets, "offsets")
    if offsets.dim() != 4:
        raise ShapeError(f"offsets: expected (B, 2, H, W), got shape {tuple(offsets.shape)}")
    h, w = offsets.shape[-2:]
    _check_offsets(offsets, (b, 2, h, w), "offsets")
    check_same_device("sources", src, "offsets", offsets)
    n_src, hs, ws = src.shape[1], src.shape[-2], src.shape[-1]
    if index is not None:
        _check_offsets_index(index, (b, 1, h, w), n_src)
        check_same_device("sources", src, "index", index)
    weights = _check_patch_weights(weights, (b, 1, h, w), "weights")
    wd = _work_dtype(sources.dtype)
    dev = src.device
    r = p // 2
    flat_src = src.to(wd).permute(2, 0, 1, 3, 4).reshape(c, -1)
    py = torch.arange(h, device=dev).view(1, h, 1)
    px = torch.arange(w, device=dev).view(1, 1, w)
    # centres of the matched source patches, padded by r (invalid outside the target)
    big = 1 << 40
    cx = torch.nn.functional.pad(px + offsets[:, 0], (r, r, r, r), value=-big)
    cy = torch.nn.functional.pad(py + offsets[:, 1], (r, r, r, r), value=-big)
    cs = torch.zeros(b, h, w, dtype=torch.long, device=dev) if index is None else index[:, 0]
    cs = torch.nn.functional.pad(cs, (r, r, r, r))
    wt = torch.ones(b, h, w, dtype=wd, device=dev) if weights is None else weights[:, 0].to(wd).expand(b, h, w)
    wt = torch.nn.functional.pad(wt, (r, r, r, r))
    bidx = torch.arange(b, device=dev).view(b, 1, 1)
    num = torch.zeros(c, b, h, w, dtype=wd, device=dev)
    den = torch.zeros(b, h, w, dtype=wd, device=dev)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            # patch centred at p = q - d proposes S(c(p) + d) for q
            sl = (slice(None), slice(r - dy, r - dy + h), slice(r - dx, r - dx + w))
            sx, sy, ss = cx[sl] + dx, cy[sl] + dy, cs[sl]
            ok = (sx >= 0) & (sx < ws) & (sy >= 0) & (sy < hs)
            idx = (((bidx * n_src + ss) * hs + sy.clamp(0, hs - 1)) * ws + sx.clamp(0, ws - 1)).reshape(-1)
            wq = wt[sl] * ok
            num.addcmul_(flat_src.index_select(1, idx).view(c, b, h, w), wq)
            den.add_(wq)
    return num.transpose(0, 1), den.unsqueeze(1)


def _check_offsets_index(index: torch.Tensor, shape: tuple[int, ...], n_src: int) -> None:
    check_tensor(index, "index")
    if index.dtype != torch.long:
        raise DTypeError(f"index: expected a long (int64) tensor of source indices, got {index.dtype}")
    if tuple(index.shape) != shape:
        raise ShapeError(f"index: expected shape {shape}, got {tuple(index.shape)}")
    if index.numel() and (int(index.min()) < 0 or int(index.max()) >= n_src):
        raise ShapeError(f"index: expected source indices in [0, {n_src - 1}], got [{int(index.min())}, {int(index.max())}]")


def _divide(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    return torch.where(den > 0, num / torch.where(den > 0, den, torch.ones_like(den)), torch.zeros_like(num))


def patchmatch_vote(sources: torch.Tensor, offsets: torch.Tensor, index: torch.Tensor | None = None,
                    weights: torch.Tensor | None = None, *, patch_size: int = 7) -> torch.Tensor:
    """Coherence voting: every target pixel averages the overlapping source patches its NNF points to.

    ``(B, C, H', W') or (B, S, C, H', W'), offsets (B, 2, H, W)[, index (B, 1, H, W)][, weights (B, 1, H, W)]
    -> (B, C, H, W)``: ``T(q) = sum_{p: q in patch(p)} w(p) S_{index(p)}(q + offset(p)) / sum w(p)``. With the
    identity NNF (zero offsets) the result is the source itself (bit for bit for float32 and half precision:
    the sums accumulate in float64; to rounding for float64).

    Args:
        sources: ``(B, C, H', W')`` or a stack ``(B, S, C, H', W')``, float.
        offsets: NNF offsets ``(B, 2, H, W)`` long ``(dx, dy)`` (from :func:`patchmatch_search`).
        index: source index ``(B, 1, H, W)`` long for a stack of sources (None: source 0).
        weights: optional per-patch weights ``(B, 1, H, W)`` >= 0 (e.g. ``exp(-cost / sigma^2)``, or a mask).
        patch_size: odd patch side ``P`` (the one used by the search).

    Returns:
        voted target ``(B, C, H, W)``, dtype of ``sources``; 0 where no patch votes (all weights 0).

    Raises:
        DTypeError / ShapeError: bad tensors. ValueRangeError: negative weights. DeviceError. ConfigError: bad
        ``patch_size``.

    References:
        Y. Wexler, E. Shechtman and M. Irani, "Space-time completion of video", TPAMI 29(3), 2007; D. Simakov,
        Y. Caspi, E. Shechtman and M. Irani, "Summarizing visual data using bidirectional similarity", CVPR 2008;
        seed 002 section 3.4.3.2.

    Example:
        >>> src = torch.rand(1, 3, 16, 16)
        >>> out = patchmatch_vote(src, torch.zeros(1, 2, 16, 16, dtype=torch.long))
        >>> torch.allclose(out, src)
        True
    """
    num, den = coherence_sums(sources, offsets, index, weights, patch_size=patch_size)
    return _divide(num, den).to(sources.dtype)


def completeness_sums(sources: torch.Tensor, offsets: torch.Tensor, weights: torch.Tensor | None = None, *,
                      size: tuple[int, int], patch_size: int = 7) -> tuple[torch.Tensor, torch.Tensor]:
    """Numerator and denominator of completeness voting (source patches splatted through the reverse NNF).

    ``(B, [S,] C, H', W'), offsets (B, [S,] 2, H', W')[, weights (B, [S,] 1, H', W')] -> (B, C, H, W),
    (B, 1, H, W)`` float64 with ``(H, W) = size``; see :func:`patchmatch_vote_completeness`.

    Example:
        >>> x = torch.rand(1, 1, 8, 8)
        >>> num, den = completeness_sums(x, torch.zeros(1, 2, 8, 8, dtype=torch.long), size=(8, 8), patch_size=3)
        >>> torch.allclose((num / den).float(), x)
        True
    """
    p = _check_patch_size(patch_size)
    check_float(sources, "sources")
    if sources.dim() not in (4, 5):
        raise ShapeError(f"sources: expected (B, C, H', W') or (B, S, C, H', W'), got shape {tuple(sources.shape)}")
    if (not isinstance(size, (tuple, list)) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in size)):
        raise ConfigError(f"size: expected a (H, W) pair of non-negative ints, got {size!r}")
    h, w = int(size[0]), int(size[1])
    b, c = sources.shape[0], sources.shape[-3]
    src, multi = _as_sources(sources, b, c)
    n_src, hs, ws = src.shape[1], src.shape[-2], src.shape[-1]
    want = (b, n_src, 2, hs, ws) if multi else (b, 2, hs, ws)
    _check_offsets(offsets, want, "offsets")
    check_same_device("sources", src, "offsets", offsets)
    off = offsets if multi else offsets.unsqueeze(1)
    wshape = (b, n_src, 1, hs, ws) if multi else (b, 1, hs, ws)
    weights = _check_patch_weights(weights, wshape, "weights")
    wd = _work_dtype(sources.dtype)
    dev = src.device
    r = p // 2
    # per source pixel s: target centre t(s) = s + offset(s); flattened over (B, S)
    py = torch.arange(hs, device=dev).view(1, 1, hs, 1)
    px = torch.arange(ws, device=dev).view(1, 1, 1, ws)
    tx, ty = px + off[:, :, 0], py + off[:, :, 1]  # (B, S, H', W')
    wsrc = torch.ones(b, n_src, hs, ws, dtype=wd, device=dev)
    if weights is not None:
        wsrc = (weights if multi else weights.unsqueeze(1))[:, :, 0].to(wd).expand(b, n_src, hs, ws)
    spad = torch.nn.functional.pad(src.to(wd).flatten(0, 1), (r, r, r, r)).view(b, n_src, c, hs + 2 * r, ws + 2 * r)
    inside = torch.nn.functional.pad(torch.ones(1, 1, hs, ws, dtype=wd, device=dev), (r, r, r, r))[0, 0]
    bidx = torch.arange(b, device=dev).view(b, 1, 1, 1)
    num = torch.zeros(c, b * h * w + 1, dtype=wd, device=dev)  # last slot: dump for votes outside the target
    den = torch.zeros(b * h * w + 1, dtype=wd, device=dev)
    dump = b * h * w
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            # source patch s sends S(s + d) to target pixel t(s) + d
            qx, qy = tx + dx, ty + dy
            ok = (qx >= 0) & (qx < w) & (qy >= 0) & (qy < h)
            val_ok = inside[r + dy : r + dy + hs, r + dx : r + dx + ws]
            wq = (wsrc * val_ok).masked_fill(~ok, 0.0).reshape(-1)
            tgt = torch.where(ok, (bidx * h + qy.clamp(0, h - 1)) * w + qx.clamp(0, w - 1), torch.full_like(qx, dump))
            tgt = tgt.reshape(-1)
            vals = spad[:, :, :, r + dy : r + dy + hs, r + dx : r + dx + ws]  # (B, S, C, H', W')
            vals = vals.permute(2, 0, 1, 3, 4).reshape(c, -1) * wq
            num.index_add_(1, tgt, vals)
            den.index_add_(0, tgt, wq)
    num = num[:, :dump].view(c, b, h, w).transpose(0, 1)
    return num, den[:dump].view(b, 1, h, w)


def patchmatch_vote_completeness(sources: torch.Tensor, offsets: torch.Tensor, weights: torch.Tensor | None = None,
                                 *, size: tuple[int, int], patch_size: int = 7) -> torch.Tensor:
    """Completeness voting: source patches splat into the target through the reverse (source -> target) NNF.

    ``(B, C, H', W'), offsets (B, 2, H', W')`` (or a stack ``(B, S, C, H', W')`` with ``(B, S, 2, H', W')``)
    ``[, weights (B, [S,] 1, H', W')] -> (B, C, H, W)``: source pixel ``s`` matched to target centre
    ``t = s + offset(s)`` (offsets from ``patchmatch_search(source, target)``) adds ``w(s) S(s + d)`` to target
    pixel ``t + d`` for all ``d``; the result is the weighted mean per target pixel (0 where nothing lands).

    Args:
        sources: ``(B, C, H', W')`` or ``(B, S, C, H', W')`` float.
        offsets: reverse NNF offsets, ``(B, 2, H', W')`` or ``(B, S, 2, H', W')`` long.
        weights: optional per-source-patch weights ``>= 0``, ``(B, 1, H', W')`` or ``(B, S, 1, H', W')``.
        size: target ``(H, W)``.
        patch_size: odd patch side ``P``.

    Returns:
        ``(B, C, H, W)``, dtype of ``sources``.

    Raises:
        DTypeError / ShapeError / ValueRangeError / DeviceError / ConfigError: bad inputs.

    References:
        Simakov et al., CVPR 2008 (completeness term); seed 002 eq. 3.45.

    Example:
        >>> src = torch.rand(1, 3, 12, 12)
        >>> out = patchmatch_vote_completeness(src, torch.zeros(1, 2, 12, 12, dtype=torch.long), size=(12, 12))
        >>> torch.allclose(out, src)
        True
    """
    num, den = completeness_sums(sources, offsets, weights, size=size, patch_size=patch_size)
    return _divide(num, den).to(sources.dtype)


def vote_bds(sources: torch.Tensor, offsets: torch.Tensor, reverse_offsets: torch.Tensor,
             index: torch.Tensor | None = None, weights: torch.Tensor | None = None,
             reverse_weights: torch.Tensor | None = None, *, patch_size: int = 7, coherence: float = 0.7,
             completeness: float = 0.3) -> torch.Tensor:
    """Bidirectional (coherence + completeness) voting, each term normalised by its number of patches.

    ``sources (B, [S,] C, H', W'), offsets (B, 2, H, W), reverse_offsets (B, [S,] 2, H', W') -> (B, C, H, W)``:
    ``T = (a_coh / N_T num_coh + a_comp / N_S num_comp) / (a_coh / N_T den_coh + a_comp / N_S den_comp)`` with
    ``N_T = H W``, ``N_S = S H' W'`` (Simakov et al. 2008's update; ``a`` = 0.7 / 0.3 as in Sen et al. 2012; the
    two are normalised to sum 1).

    Args:
        sources: ``(B, C, H', W')`` or ``(B, S, C, H', W')``.
        offsets: target -> source NNF ``(B, 2, H, W)`` long; ``index`` ``(B, 1, H, W)`` for a stack.
        reverse_offsets: source -> target NNF, ``(B, 2, H', W')`` or ``(B, S, 2, H', W')`` long.
        index: optional source index of ``offsets``.
        weights / reverse_weights: optional per-patch weights of the two fields (see the two voting functions).
        patch_size: odd patch side.
        coherence / completeness: term weights ``>= 0``, not both 0.

    Returns:
        ``(B, C, H, W)``, dtype of ``sources``.

    Raises:
        ConfigError: bad weights or patch size. Others as :func:`patchmatch_vote`.

    Example:
        >>> src = torch.rand(1, 3, 12, 12)
        >>> z = torch.zeros(1, 2, 12, 12, dtype=torch.long)
        >>> torch.allclose(vote_bds(src, z, z), src)
        True
    """
    a = check_positive(coherence, "coherence", allow_zero=True)
    bw = check_positive(completeness, "completeness", allow_zero=True)
    if a + bw == 0:
        raise ConfigError("coherence, completeness: expected at least one weight > 0, got both 0")
    a, bw = a / (a + bw), bw / (a + bw)
    check_tensor(offsets, "offsets")
    if offsets.dim() != 4:
        raise ShapeError(f"offsets: expected (B, 2, H, W), got shape {tuple(offsets.shape)}")
    h, w = offsets.shape[-2:]
    n_coh, d_coh = coherence_sums(sources, offsets, index, weights, patch_size=patch_size)
    n_cmp, d_cmp = completeness_sums(sources, reverse_offsets, reverse_weights, size=(h, w), patch_size=patch_size)
    n_t = max(h * w, 1)
    n_s = max(sources[..., 0, :, :].numel() // max(sources.shape[0], 1), 1)  # S H' W'
    num = n_coh * (a / n_t) + n_cmp * (bw / n_s)
    den = d_coh * (a / n_t) + d_cmp * (bw / n_s)
    return _divide(num, den).to(sources.dtype)


@register_op(
    "patchmatch.vote",
    inputs=("images", "nnf"),
    outputs=("ldr",),
    function=patchmatch_vote,
    optional_inputs=("nnf_index",),
    differentiable=True,
    compilable=False,
    deterministic=True,
)
class PatchMatchVote(HDROp):
    """Coherence voting of source patches through a nearest-neighbour field (Wexler et al. 2007).

    ``(B, [S,] C, H', W'), (B, 2, H, W)[, nnf_index (B, 1, H, W)] -> (B, C, H, W)``; see :func:`patchmatch_vote`.

    Example:
        >>> src = torch.rand(1, 2, 3, 8, 8)
        >>> op = PatchMatchVote(patch_size=3)
        >>> out = op(src, torch.zeros(1, 2, 8, 8, dtype=torch.long), nnf_index=torch.ones(1, 1, 8, 8, dtype=torch.long))
        >>> torch.allclose(out, src[:, 1])
        True
    """

    def __init__(self, *, patch_size: int = 7) -> None:
        super().__init__()
        _check_patch_size(patch_size)
        self._store_config(patch_size=patch_size)

    def forward(self, sources: torch.Tensor, nnf: torch.Tensor, nnf_index: torch.Tensor | None = None) -> torch.Tensor:
        return patchmatch_vote(sources, nnf, nnf_index, **self.get_config())
