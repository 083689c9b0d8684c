"""The Table 1 statistics: accuracy intervals and the paired window comparison, with known answers."""

from __future__ import annotations

import pytest

from evsort.datasets.experiment import paired_difference, wilson_interval


def test_wilson_interval_known_answers():
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    # narrower with more samples at the same accuracy
    assert wilson_interval(500, 1000)[1] - wilson_interval(500, 1000)[0] < hi - lo


def test_paired_difference_counts_each_common_sample_once():
    a = {"indices": [3, 4, 5, 6, 9], "true": [0, 1, 2, 3, 0], "predicted": [0, 1, 0, 0, 1]}  # right on 3, 4
    b = {"indices": [6, 5, 4, 3], "true": [3, 2, 1, 0], "predicted": [3, 2, 0, 0]}  # right on 6, 5, 3; 9 absent
    d = paired_difference(a, b)
    assert d["samples"] == 4 and d["difference"] == pytest.approx(0.25)  # per sample: 0, -1, +1, +1
    half = 1.96 * (2.75 / 3 / 4) ** 0.5
    assert d["ci95"] == pytest.approx([0.25 - half, 0.25 + half])
    assert d["only_b_right"] == 2 and d["only_a_right"] == 1
    assert paired_difference(a, {"indices": [], "true": [], "predicted": []}) is None


def test_paired_lines_pair_results_of_one_data_set_file_only():
    from evsort.datasets.experiment import _paired_lines

    per = {"indices": [0, 1, 2], "true": [0, 1, 0], "predicted": [0, 1, 1]}
    first = {"label": "A", "ours": {"beans": {"per_sample": per, "dataset": "beans600.h5"}}}
    same = {"label": "B", "ours": {"beans": {"per_sample": per, "dataset": "beans600.h5"}}}
    other = {"label": "C", "ours": {"beans": {"per_sample": per, "dataset": "beans40.h5"}}}
    lines = _paired_lines({"rows": {"a": first, "b": same, "c": other}}, ["beans"])
    assert len([x for x in lines if x.startswith("- beans: B − A")]) == 1
    assert not any("C − A" in x for x in lines)  # indices 0-2 of another file are other beans
