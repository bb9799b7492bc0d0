"""Shared fixtures: device and dtype parametrisation, seeded generators, the real data folder."""

from __future__ import annotations

import os
import pathlib

import pytest
import torch

# Tests use small tensors: one intra-op thread avoids oversubscription on shared 2-core machines (where two
# threads were measured ~40x slower). Override with TORCHHDR_TEST_THREADS.
torch.set_num_threads(int(os.environ.get("TORCHHDR_TEST_THREADS", "1")))

REPO = pathlib.Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
DTYPES = [torch.float32, torch.float64]


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(params=DTYPES, ids=["f32", "f64"])
def dtype(request) -> torch.dtype:
    return request.param


@pytest.fixture
def generator() -> torch.Generator:
    return torch.Generator().manual_seed(1234)


@pytest.fixture(scope="session")
def data_dir() -> pathlib.Path:
    """../shared/data next to the repo; tests that need it skip when it is absent."""
    if not DATA.is_dir():
        pytest.skip(f"real test data not found at {DATA} (see ../shared/data/README.md)")
    return DATA


def need(path: pathlib.Path) -> pathlib.Path:
    """Skip the calling test with a clear reason when a data file is missing."""
    if not path.exists():
        pytest.skip(f"test data file missing: {path}")
    return path
