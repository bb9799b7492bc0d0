"""read_emor / read_invemor on the published EMoR basis files, plus damaged copies."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchhdr.core.errors import StackReadError
from torchhdr.io.emor import EMoRBasis, InvEMoRBasis, read_emor, read_invemor

from ..conftest import need


@pytest.fixture(scope="module")
def emor_path(data_dir):
    return need(data_dir / "crf" / "emor" / "emor.txt")


@pytest.fixture(scope="module")
def invemor_path(data_dir):
    return need(data_dir / "crf" / "emor" / "invemor.txt")


def test_read_emor_real_file(emor_path, data_dir):
    b = read_emor(emor_path)
    assert isinstance(b, EMoRBasis) and b.size == 25
    assert b.E.shape == (1024,) and b.f0.shape == (1024,) and b.h.shape == (25, 1024)
    assert b.E.dtype == b.f0.dtype == b.h.dtype == torch.float64
    # the grid is E_k = k / 1023 (printed to 7 digits), f0 is a normalised increasing response
    torch.testing.assert_close(b.E, torch.linspace(0, 1, 1024, dtype=torch.float64), atol=1e-6, rtol=0)
    assert float(b.f0[0]) == 0.0 and float(b.f0[-1]) == 1.0 and bool((b.f0.diff() >= 0).all())
    # basis functions vanish at both ends (so f(0) = 0, f(1) = 1 for any coefficients) and are orthonormal (PCA)
    assert float(b.h[:, [0, -1]].abs().max()) < 1e-12
    torch.testing.assert_close(b.h @ b.h.T, torch.eye(25, dtype=torch.float64), atol=1e-6, rtol=0)
    # the same irradiance grid as the DoRF curves
    dorf = data_dir / "crf" / "dorf" / "dorf_201_curves.npz"
    if dorf.exists():
        with np.load(dorf) as d:
            assert np.abs(d["I"][0].astype(np.float64) - b.E.numpy()).max() < 1e-6


def test_read_invemor_real_file(invemor_path):
    inv = read_invemor(invemor_path)
    assert isinstance(inv, InvEMoRBasis) and inv.size == 25
    assert inv.B.shape == (1024,) and inv.g0.shape == (1024,) and inv.hinv.shape == (25, 1024)
    assert float(inv.g0[0]) == 0.0 and float(inv.g0[-1]) == 1.0 and bool((inv.g0.diff() >= 0).all())
    torch.testing.assert_close(inv.hinv @ inv.hinv.T, torch.eye(25, dtype=torch.float64), atol=1e-6, rtol=0)


def test_to_casts_every_tensor(emor_path):
    b = read_emor(emor_path).to(torch.float32)
    assert b.E.dtype == b.f0.dtype == b.h.dtype == torch.float32


def test_layout_independent(tmp_path, emor_path):
    # one number per line and extra spaces around labels parse the same
    text = emor_path.read_text()
    tokens = text.replace("h(", "h (").split()
    alt = tmp_path / "emor_one_per_line.txt"
    alt.write_text("\n".join(tokens) + "\n")
    a, b = read_emor(emor_path), read_emor(alt)
    assert torch.equal(a.h, b.h) and torch.equal(a.E, b.E) and torch.equal(a.f0, b.f0)


def test_truncated_file_raises_naming_file(tmp_path, emor_path):
    lines = emor_path.read_text().splitlines()
    bad = tmp_path / "emor_truncated.txt"
    bad.write_text("\n".join(lines[: len(lines) - 10]) + "\n")  # last section h(25) loses 40 samples
    with pytest.raises(StackReadError, match=r"emor_truncated\.txt.*h\(25\).*expected 1024 samples.*got 984"):
        read_emor(bad)


def test_missing_section_and_bad_numbers(tmp_path, emor_path):
    text = emor_path.read_text()
    no_f0 = tmp_path / "no_f0.txt"
    no_f0.write_text(text.replace("f0 =", "g1 ="))
    with pytest.raises(StackReadError, match=r"no_f0\.txt.*(missing section 'f0|unexpected section)"):
        read_emor(no_f0)
    garbled = tmp_path / "garbled.txt"
    garbled.write_text(text.replace("9.775171e-004", "9.77xx71e-004", 1))
    with pytest.raises(StackReadError, match=r"garbled\.txt.*section 'E'.*expected numbers.*9\.77xx71e-004"):
        read_emor(garbled)
    with pytest.raises(StackReadError, match=r"emor\.txt: missing section 'B ='"):
        read_invemor(emor_path)  # forward file is not an inverse basis


def test_missing_file_and_empty(tmp_path):
    with pytest.raises(StackReadError, match="nope.txt.*not found"):
        read_emor(tmp_path / "nope.txt")
    empty = tmp_path / "empty.txt"
    empty.write_text("")
    with pytest.raises(StackReadError, match=r"empty\.txt.*found none"):
        read_emor(empty)
