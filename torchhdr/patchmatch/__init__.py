"""PatchMatch nearest-neighbour fields, patch voting and bidirectional similarity (general, reusable).

``patchmatch_search`` (Barnes et al. 2009) finds for every target pixel a similar source patch (one or several
sources, masks, weights, search window, optional PCA projection); ``patchmatch_vote`` (coherence),
``patchmatch_vote_completeness`` and ``vote_bds`` rebuild a target from the matched patches; ``bds_energy`` is the
bidirectional similarity of Simakov et al. 2008 (seed 002 eq. 3.45). Building blocks of ``deghost.sen2012``.
"""

from .bds import bds_energy
from .search import (
    PatchMatchSearch,
    patch_cost,
    patchmatch_search,
    pca_patch_basis,
    upsample_nnf,
)
from .vote import (
    PatchMatchVote,
    coherence_sums,
    completeness_sums,
    patchmatch_vote,
    patchmatch_vote_completeness,
    vote_bds,
)

__all__ = [
    "PatchMatchSearch",
    "PatchMatchVote",
    "bds_energy",
    "coherence_sums",
    "completeness_sums",
    "patch_cost",
    "patchmatch_search",
    "patchmatch_vote",
    "patchmatch_vote_completeness",
    "pca_patch_basis",
    "upsample_nnf",
    "vote_bds",
]
