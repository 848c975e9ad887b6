"""Shared test helpers: locating the read-only shared data folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).resolve().parent / "data"


def shared_dir() -> Path:
    """The shared data folder: $IMUJOINT_SHARED or the ``shared`` folder beside the repository."""
    env = os.environ.get("IMUJOINT_SHARED")
    return Path(env) if env else REPO.parent / "shared"


@pytest.fixture
def shared() -> Path:
    d = shared_dir()
    if not (d / "data").is_dir():
        pytest.skip(f"shared data folder not present at {d}")
    return d
