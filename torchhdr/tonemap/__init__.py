"""Tone mapping: Reinhard et al. 2002 global operator and simple gamma display encoding."""

from .gamma import TonemapGamma, tonemap_gamma
from .reinhard import TonemapReinhard2002, reinhard2002_statistics, tonemap_reinhard2002

__all__ = ["tonemap_reinhard2002", "reinhard2002_statistics", "TonemapReinhard2002", "tonemap_gamma", "TonemapGamma"]
