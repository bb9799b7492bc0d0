"""Radiance merges (Debevec log domain, linear domain) and their weighting functions."""

from ._engine import MERGE_WEIGHT_MODES
from .debevec import MergeDebevec, merge_debevec
from .linear import MergeLinear, merge_linear
from .weights import MERGE_WEIGHTS, merge_weights, weight_floor, weights_hat, weights_opencv

__all__ = [
    "MERGE_WEIGHTS",
    "MERGE_WEIGHT_MODES",
    "MergeDebevec",
    "MergeLinear",
    "merge_debevec",
    "merge_linear",
    "merge_weights",
    "weight_floor",
    "weights_hat",
    "weights_opencv",
]
