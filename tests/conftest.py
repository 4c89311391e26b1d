"""Fixtures shared by every test module: seeded randomness and the real-data folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture
def rng() -> np.random.Generator:
    """A freshly seeded generator, so every test draws the same samples."""
    return np.random.default_rng(0)


@pytest.fixture
def shared_data() -> Path:
    """The real captures in ../shared/data (next to the repository); skips when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent (it is not part of the repository)")
    return SHARED_DATA
