"""Shared fixtures: where the real sample recordings are, Qt offscreen, temp outputs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# CI must be repeatable: property and fuzz tests draw the same examples every run there.
# Locally they explore new ones (and keep failures in .hypothesis/).
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL = SHARED / "data" / "real"


def real_file(rel: str) -> Path:
    """Path of a file under ../shared/data/real; skips the test when it is absent."""
    p = REAL / rel
    if not p.exists():
        pytest.skip(f"real sample {rel} not available (../shared absent)")
    return p


@pytest.fixture
def real():
    """Call with a path relative to ../shared/data/real."""
    return real_file
