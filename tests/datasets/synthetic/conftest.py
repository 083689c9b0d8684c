"""Small simulated recordings shared by the simulator tests (rendered once per session)."""

from __future__ import annotations

import pytest

from evsort.datasets.synthetic import simulate


@pytest.fixture(scope="session")
def freefall_clean():
    """Four balls, one per ring count, no background activity or hot pixels: ``(recording, all chunks joined)``."""
    rec = simulate("freefall", objects=4, seed=11, noise_hz=0, hot_pixels=0)
    return rec, rec.read_all()


@pytest.fixture(scope="session")
def conveyor_clean():
    """Four beans, two of each kind, no background activity or hot pixels."""
    rec = simulate("conveyor", objects=4, seed=12, noise_hz=0, hot_pixels=0)
    return rec, rec.read_all()
