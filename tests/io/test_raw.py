"""read_raw: rawpy mosaic, black/white normalisation, CFA string."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchhdr.core.errors import StackReadError
from torchhdr.io import RawImage, read_raw, write_image

rawpy = pytest.importorskip("rawpy")


@pytest.fixture(scope="module")
def dng(data_dir):
    p = data_dir / "raw" / "Blackmagic.dng"
    if not p.exists():
        pytest.skip(f"missing {p}")
    return p


@pytest.fixture(scope="module")
def reference(dng):
    with rawpy.imread(str(dng)) as r:
        return {
            "visible": np.array(r.raw_image_visible, copy=True),
            "pattern": np.array(r.raw_pattern, copy=True),
            "desc": r.color_desc.decode(),
        }


@pytest.fixture(scope="module")
def raw_unclipped(dng):
    return read_raw(dng, clip=False)


def test_blackmagic_metadata(raw_unclipped, reference):
    raw = raw_unclipped
    assert isinstance(raw, RawImage)
    assert raw.mosaic.shape == (1, 2176, 4128) and raw.mosaic.dtype == torch.float32
    assert raw.black_level == [512.0] * 4 and raw.white_level == 65535.0
    assert raw.color_desc == "RGBG" and raw.cfa == "RGGB"
    # the CFA string is the colour names of LibRaw's pattern at the visible area's top-left 2x2
    assert raw.cfa == "".join(reference["desc"][i] for i in reference["pattern"][:2, :2].reshape(-1))
    assert "ExposureTime" not in raw.exif  # this file records no exposure


def test_normalisation_matches_formula(raw_unclipped, reference):
    vis = reference["visible"].astype(np.float64)
    expected = (vis - 512.0) / (65535.0 - 512.0)
    assert np.allclose(raw_unclipped.mosaic[0].numpy(), expected, rtol=0, atol=1e-7)
    assert float(raw_unclipped.mosaic.min()) < 0  # the file has pixels below the black level
    clipped = torch.clamp(raw_unclipped.mosaic, 0, 1)
    assert float(clipped.max()) <= 1.0


def test_clip_default(dng, raw_unclipped):
    raw = read_raw(dng)
    assert float(raw.mosaic.min()) == 0.0 and float(raw.mosaic.max()) <= 1.0
    assert torch.equal(raw.mosaic, raw_unclipped.mosaic.clamp(0, 1))


def test_not_a_raw(tmp_path):
    png = write_image(tmp_path / "frame.png", torch.zeros(3, 4, 4))
    with pytest.raises(StackReadError, match=r"frame\.png: cannot read RAW file"):
        read_raw(png)
    junk = tmp_path / "junk.dng"
    junk.write_bytes(b"II*\x00" + b"\x00" * 100)
    with pytest.raises(StackReadError, match=r"junk\.dng: cannot read RAW file"):
        read_raw(junk)
    with pytest.raises(StackReadError, match=r"missing\.cr2.*not found"):
        read_raw(tmp_path / "missing.cr2")
