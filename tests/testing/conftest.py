"""Fixtures for tests/testing: run single-threaded (the suite shares 2 CPU cores; intra-op threads only add
contention overhead for these small tensors)."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
