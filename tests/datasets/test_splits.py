"""Stratified, seeded splits."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.datasets.splits import split_counts, stratified_split
from evsort.inspection.errors import ConfigError


def test_split_is_an_exact_stratified_partition():
    labels = np.repeat([0, 1, 2, -1], [2000, 37, 501, 4])
    train, val, test = stratified_split(labels, (0.8, 0.1, 0.1), seed=3)
    together = np.concatenate([train, val, test])
    assert np.array_equal(np.sort(together), np.arange(len(labels)))
    for cls, n in ((0, 2000), (1, 37), (2, 501), (-1, 4)):
        got = [int((labels[part] == cls).sum()) for part in (train, val, test)]
        assert got == split_counts(n, (0.8, 0.1, 0.1))
    assert [int((labels[train] == 0).sum()), int((labels[val] == 0).sum())] == [1600, 200]
    assert split_counts(37, (0.8, 0.1, 0.1)) == [30, 4, 3]


def test_split_is_deterministic_by_seed():
    labels = np.random.default_rng(0).integers(0, 4, 500)
    a = stratified_split(labels, (0.7, 0.3), seed=11)
    b = stratified_split(labels, (0.7, 0.3), seed=11)
    c = stratified_split(labels, (0.7, 0.3), seed=12)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_bad_fractions_are_refused():
    with pytest.raises(ConfigError):
        stratified_split([0, 1], (0.8, 0.3), seed=0)
    with pytest.raises(ConfigError):
        stratified_split([0, 1], (1.2, -0.2), seed=0)
