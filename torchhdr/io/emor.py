"""Readers of the EMoR camera response basis files (``emor.txt``, ``invemor.txt``) of Grossberg & Nayar.

The files are plain text: sections introduced by a label ending in ``=`` (``E =``, ``f0 =``, ``h(1)=`` ... ``h(25)=``
in ``emor.txt``; ``B =``, ``g0 =``, ``hinv(1)=`` ... in ``invemor.txt``), each followed by the same number of
whitespace-separated samples (1024 in the published files, four a line). The parser does not depend on the line
layout: it splits on labels and reads every number that follows one.

References:
    M. D. Grossberg and S. K. Nayar, "Modeling the Space of Camera Response Functions", IEEE TPAMI 26(10), 2004
    (EMoR: ``f = f0 + sum_m c_m h_m``); "What is the Space of Camera Response Functions?", CVPR 2003 (DoRF).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import torch

from ..core.errors import StackReadError
from ._common import readable_file

__all__ = ["EMoRBasis", "InvEMoRBasis", "read_emor", "read_invemor"]

_LABEL = re.compile(r"([A-Za-z_][A-Za-z0-9_]*(?:\s*\(\s*\d+\s*\))?)\s*=")
_INDEXED = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\((\d+)\)$")


@dataclass(frozen=True)
class EMoRBasis:
    """EMoR forward-response basis: ``f(E) = f0(E) + sum_m c_m h_m(E)`` sampled on the irradiance grid ``E``.

    Attributes:
        E: ``(K,)`` float64 normalised irradiance grid in [0, 1] (increasing).
        f0: ``(K,)`` float64 mean forward response, ``f0(0) = 0``, ``f0(1) = 1``.
        h: ``(M, K)`` float64 basis functions (principal components), ``h_m(0) = h_m(1) = 0``.
    """

    E: torch.Tensor
    f0: torch.Tensor
    h: torch.Tensor

    @property
    def size(self) -> int:
        """Number of basis functions ``M``."""
        return int(self.h.shape[0])

    def to(self, *args, **kwargs) -> EMoRBasis:
        """Move / cast every tensor (same arguments as :meth:`torch.Tensor.to`)."""
        return EMoRBasis(self.E.to(*args, **kwargs), self.f0.to(*args, **kwargs), self.h.to(*args, **kwargs))


@dataclass(frozen=True)
class InvEMoRBasis:
    """Inverse EMoR basis: ``g(B) = g0(B) + sum_m c_m hinv_m(B)`` sampled on the brightness grid ``B``.

    Attributes:
        B: ``(K,)`` float64 normalised brightness (pixel value) grid in [0, 1].
        g0: ``(K,)`` float64 mean inverse response.
        hinv: ``(M, K)`` float64 inverse basis functions.
    """

    B: torch.Tensor
    g0: torch.Tensor
    hinv: torch.Tensor

    @property
    def size(self) -> int:
        """Number of basis functions ``M``."""
        return int(self.hinv.shape[0])

    def to(self, *args, **kwargs) -> InvEMoRBasis:
        """Move / cast every tensor (same arguments as :meth:`torch.Tensor.to`)."""
        return InvEMoRBasis(self.B.to(*args, **kwargs), self.g0.to(*args, **kwargs), self.hinv.to(*args, **kwargs))


def _parse(path: str | os.PathLike[str], grid: str, mean: str, basis: str) -> tuple[torch.Tensor, ...]:
    p: Path = readable_file(path, "EMoR basis file")
    try:
        text = p.read_text(encoding="ascii", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise StackReadError(f"{p}: cannot read EMoR basis file: {exc}") from exc
    labels = list(_LABEL.finditer(text))
    if not labels:
        raise StackReadError(f"{p}: expected EMoR sections '{grid} =', '{mean} =', '{basis}(1)=' ..., found none")
    if text[: labels[0].start()].strip():
        raise StackReadError(f"{p}: unexpected text before the first section label {labels[0].group(1)!r}")
    sections: dict[str, list[float]] = {}
    for i, m in enumerate(labels):
        name = re.sub(r"\s+", "", m.group(1))
        end = labels[i + 1].start() if i + 1 < len(labels) else len(text)
        body = text[m.end() : end].split()
        try:
            values = [float(v) for v in body]
        except ValueError:
            bad = next(v for v in body if not _is_float(v))
            raise StackReadError(f"{p}: section {name!r}: expected numbers, got {bad!r}") from None
        if name in sections:
            raise StackReadError(f"{p}: section {name!r} appears twice")
        sections[name] = values
    for need in (grid, mean):
        if need not in sections:
            raise StackReadError(f"{p}: missing section '{need} =' (found {', '.join(sections)})")
    idx: dict[int, list[float]] = {}
    for name, values in sections.items():
        m = _INDEXED.match(name)
        if m and m.group(1) == basis:
            idx[int(m.group(2))] = values
        elif name not in (grid, mean):
            raise StackReadError(f"{p}: unexpected section {name!r} (expected {grid}, {mean}, {basis}(m))")
    if not idx:
        raise StackReadError(f"{p}: missing basis sections '{basis}(1)=' ...")
    n_basis = len(idx)
    if sorted(idx) != list(range(1, n_basis + 1)):
        raise StackReadError(f"{p}: expected basis sections {basis}(1) .. {basis}({n_basis}), got indices {sorted(idx)}")
    k = len(sections[grid])
    if k < 2:
        raise StackReadError(f"{p}: section '{grid}': expected at least 2 samples, got {k}")
    rows = [(mean, sections[mean])] + [(f"{basis}({j})", idx[j]) for j in range(1, n_basis + 1)]
    for name, values in rows:
        if len(values) != k:
            raise StackReadError(
                f"{p}: section {name!r}: expected {k} samples (as in '{grid}'), got {len(values)} (truncated file?)"
            )
    g = torch.tensor(sections[grid], dtype=torch.float64)
    m0 = torch.tensor(sections[mean], dtype=torch.float64)
    h = torch.tensor([idx[j] for j in range(1, n_basis + 1)], dtype=torch.float64)
    if not bool(torch.isfinite(g).all() and torch.isfinite(m0).all() and torch.isfinite(h).all()):
        raise StackReadError(f"{p}: expected finite samples, got NaN/Inf")
    if not bool((g.diff() > 0).all()):
        raise StackReadError(f"{p}: section '{grid}': expected a strictly increasing grid")
    return g, m0, h


def _is_float(v: str) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True


def read_emor(path: str | os.PathLike[str]) -> EMoRBasis:
    """Read the EMoR forward basis ``emor.txt``: grid ``E``, mean response ``f0`` and basis ``h(1..M)``.

    Args:
        path: path of ``emor.txt`` (sections ``E =``, ``f0 =``, ``h(1)=`` ... each with K samples).

    Returns:
        :class:`EMoRBasis` with float64 tensors ``E (K,)``, ``f0 (K,)``, ``h (M, K)`` (K = 1024, M = 25 for the
        published file).

    Raises:
        StackReadError: the file is missing or unreadable, a section is missing, duplicated, non-numeric or has the
            wrong number of samples (e.g. a truncated file); the message names the file.

    References:
        Grossberg & Nayar, "Modeling the Space of Camera Response Functions", TPAMI 2004.

    Example:
        >>> basis = read_emor("../shared/data/crf/emor/emor.txt")  # doctest: +SKIP
        >>> basis.h.shape  # doctest: +SKIP
        torch.Size([25, 1024])
    """
    e, f0, h = _parse(path, "E", "f0", "h")
    return EMoRBasis(e, f0, h)


def read_invemor(path: str | os.PathLike[str]) -> InvEMoRBasis:
    """Read the inverse EMoR basis ``invemor.txt``: grid ``B``, mean inverse response ``g0``, basis ``hinv(1..M)``.

    Args:
        path: path of ``invemor.txt`` (sections ``B =``, ``g0 =``, ``hinv(1)=`` ...).

    Returns:
        :class:`InvEMoRBasis` with float64 tensors ``B (K,)``, ``g0 (K,)``, ``hinv (M, K)``.

    Raises:
        StackReadError: as :func:`read_emor`.

    References:
        Grossberg & Nayar, TPAMI 2004 (inverse EMoR).

    Example:
        >>> inv = read_invemor("../shared/data/crf/emor/invemor.txt")  # doctest: +SKIP
        >>> inv.g0.shape  # doctest: +SKIP
        torch.Size([1024])
    """
    b, g0, hinv = _parse(path, "B", "g0", "hinv")
    return InvEMoRBasis(b, g0, hinv)
