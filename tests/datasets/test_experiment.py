"""The Table 1 statistics: the paired window comparison, with known answers (the accuracy interval is tested with
the other evaluation figures, tests/plugins/classifiers/test_experiment.py)."""

from __future__ import annotations

import pytest

from evsort.datasets.experiment import _epochs_and_lr, paired_difference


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


def test_a_method_without_epochs_gets_no_learning_rate_in_the_table_lines():
    assert _epochs_and_lr({"epochs_run": None, "lr": 1e-4}) == "- epochs"  # the SVM
    assert _epochs_and_lr({"epochs_run": 7, "lr": 1e-3}) == "7 epochs, lr 0.001"
