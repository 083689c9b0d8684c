"""``evsort track`` on the bundled demos prints what it printed before it kept only object records.

The golden files in ``data/`` were captured with main's ``evsort track`` that kept every
sample (``evsort track DEMO -c SCENE --truth DEMO.truth.json`` and ``... --json``), after
tracking2's early hand-off landed (the table's hand-off column).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from evsort.app.cli.main import main
from evsort.datasets import demo

DATA = Path(__file__).parent / "data"


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["freefall", "conveyor"])
def test_track_prints_the_same_table_and_score(scene, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    path, truth = demo.path(scene), demo.truth_path(scene)
    args = ["track", str(path), "-c", scene, "--truth", str(truth)]
    assert main(args) == 0
    assert capsys.readouterr().out == (DATA / f"track_{scene}_demo.txt").read_text()
    assert main([*args, "--json"]) == 0
    out = capsys.readouterr().out.replace(str(path), f"datasets/demo/{scene}_demo.aedat4")
    assert out == (DATA / f"track_{scene}_demo.json").read_text()
