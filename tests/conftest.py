"""Shared fixtures. Real photos with published reference values live in tests/data/real (each set has its
SOURCE.md and licence)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = Path(__file__).resolve().parent / "data" / "real"


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The folder of real reference sets, inside the repository so that the tests travel with a clone."""
    return REAL_DATA
