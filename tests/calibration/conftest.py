"""Fixtures for tests/calibration: the real frobisher stack."""

from __future__ import annotations

import numpy as np
import pytest

from ..conftest import need


@pytest.fixture(scope="session")
def frobisher_u8(data_dir):
    """frobisher_001 as uint8 (N, H, W, 3), read with PIL directly (no decoding differences), in capture order."""
    from PIL import Image

    folder = need(data_dir / "stacks" / "frobisher_001")
    files = sorted(folder.glob("*.jpg"))
    assert len(files) == 3
    return np.stack([np.asarray(Image.open(f).convert("RGB")) for f in files])


@pytest.fixture(scope="session")
def frobisher_times():
    """EXIF exposure times of IMG_2600..2602 (data README: 1/8, 1, 8 s)."""
    return np.array([1 / 8, 1.0, 8.0])
