"""``evsort track`` on the bundled demos prints what it printed before it kept only object records.

The golden files in ``data/`` were captured with main's ``evsort track`` that kept every
sample (``evsort track DEMO -c SCENE --truth DEMO.truth.json`` and ``... --json``), after
tracking2's early hand-off landed (the table's hand-off column); they hold for
``meanshift.placement = "smoothed"``. The presets place events while the track lives
(``"lagged"``: a fixed-lag smoother), whose hand-off states differ from the fully smoothed
ones by a few hundredths of a px/ms; the ``_lagged`` files were captured with the presets
after that change, once the printed score lines were checked to equal the smoothed ones (in the
JSON the RMS moves in the fourth decimal and two span starts by one 50 µs step).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from evsort.app.cli.main import main
from evsort.datasets import demo

DATA = Path(__file__).parent / "data"


@pytest.mark.slow
@pytest.mark.parametrize("placement", ["smoothed", "lagged"])
@pytest.mark.parametrize("scene", ["freefall", "conveyor"])
def test_track_prints_the_same_table_and_score(scene, placement, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    path, truth = demo.path(scene), demo.truth_path(scene)
    args = ["track", str(path), "-c", scene, "--truth", str(truth)]
    golden = f"track_{scene}_demo"
    if placement == "smoothed":
        args += ["--set", "meanshift.placement=smoothed"]
    else:
        golden += "_lagged"
    assert main(args) == 0
    assert capsys.readouterr().out == (DATA / f"{golden}.txt").read_text()
    assert main([*args, "--json"]) == 0
    out = capsys.readouterr().out.replace(str(path), f"datasets/demo/{scene}_demo.aedat4")
    assert out == (DATA / f"{golden}.json").read_text()
