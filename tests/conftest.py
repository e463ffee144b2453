"""Shared fixtures. Real photos with published reference values live in ../shared/data/real."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _find_real_data() -> Path:
    env = os.environ.get("POSEDETECTOR_REAL_DATA")
    if env:
        return Path(env)
    for parent in [REPO, *REPO.parents]:
        cand = parent / "shared" / "data" / "real"
        if cand.is_dir():
            return cand
    raise FileNotFoundError(
        "real reference photos not found: expected shared/data/real beside the repository "
        "(or set POSEDETECTOR_REAL_DATA)"
    )


@pytest.fixture(scope="session")
def real_data() -> Path:
    return _find_real_data()
