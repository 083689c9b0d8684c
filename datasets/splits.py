"""Stratified, seeded train/validation/test splits of a labelled data set."""

from __future__ import annotations

import numpy as np

from evsort.inspection.errors import ConfigError


def split_counts(n: int, fractions: tuple[float, ...]) -> list[int]:
    """How many of ``n`` samples go to each part.

    Each part but the last gets ``floor(n * fraction + 0.5)`` (clipped to what is
    left); the last part gets the remainder, so the counts always add up to ``n``.
    """
    counts = []
    left = n
    for f in fractions[:-1]:
        k = min(int(np.floor(n * f + 0.5)), left)
        counts.append(k)
        left -= k
    counts.append(left)
    return counts


def stratified_split(labels, fractions: tuple[float, ...], seed: int) -> list[np.ndarray]:
    """Split sample indices into parts with the same class proportions.

    Parameters
    ----------
    labels : array_like of int
        Class index per sample; every distinct value (-1 for unlabelled included)
        is one stratum.
    fractions : tuple of float
        Share of each part, e.g. ``(0.8, 0.1, 0.1)``; they must add up to 1 and
        the last part takes what rounding leaves.
    seed : int
        The same labels, fractions and seed give the same split.

    Returns
    -------
    list of ndarray
        Sorted sample indices of each part; together they are a partition of
        ``range(len(labels))``.
    """
    labels = np.asarray(labels).reshape(-1)
    fractions = tuple(float(f) for f in fractions)
    if any(f < 0 for f in fractions) or abs(sum(fractions) - 1.0) > 1e-9:
        raise ConfigError(f"split fractions must be non-negative and add up to 1, got {fractions}")
    rng = np.random.default_rng(seed)
    parts: list[list[np.ndarray]] = [[] for _ in fractions]
    for cls in np.unique(labels):
        members = np.flatnonzero(labels == cls)
        members = members[rng.permutation(members.shape[0])]
        start = 0
        for k, count in enumerate(split_counts(members.shape[0], fractions)):
            parts[k].append(members[start : start + count])
            start += count
    return [np.sort(np.concatenate(p)) if p else np.empty(0, np.int64) for p in parts]
