"""Tone mapping: Reinhard et al. 2002 global operator and simple gamma display encoding."""

from .gamma import TonemapGamma, tonemap_gamma
from .reinhard import TonemapReinhard2002, reinhard2002_statistics, tonemap_reinhard2002

__all__ = ["TonemapGamma", "TonemapReinhard2002", "reinhard2002_statistics", "tonemap_gamma", "tonemap_reinhard2002"]
