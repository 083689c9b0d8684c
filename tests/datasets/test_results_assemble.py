"""``docs/results/assemble.py``: experiment runs merged into one table (the at-size Tables 1 and 2)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "docs" / "results" / "assemble.py"


@pytest.fixture(scope="module")
def assemble():
    spec = importlib.util.spec_from_file_location("results_assemble", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.assemble


def _result(accuracy: float, samples: int, dataset: str | None, png: str, **extra) -> dict:
    res = {"accuracy": accuracy, "samples": samples, "confusion": [[1]], "train_seconds": 1.0, "epochs_run": 3}
    res.update(png=png, lr=1e-3, max_train=None, **extra)
    if dataset:
        res["dataset"] = dataset
    return res


def _row(label: str, ours: dict) -> dict:
    return {"label": label, "method": "m", "classifier": "c", "paper": {"balls": 90.0, "beans": 99.0}, "ours": ours}


def _write_run(folder: Path, rows: dict, commands: list[str]) -> Path:
    folder.mkdir(parents=True)
    for entry in rows.values():
        for res in entry["ours"].values():
            (folder / res["png"]).write_bytes(b"png")
    path = folder / "table2.json"
    path.write_text(json.dumps({"table": "table2", "rows": rows, "commands": commands}))
    return path


def test_tiny_runs_drop_out_later_runs_replace_and_only_their_commands_stay(tmp_path, assemble):
    old = _write_run(
        tmp_path / "old",
        {
            "a": _row(
                "A", {"balls": _result(0.25, 40, None, "a_balls.png"), "beans": _result(0.9, 120, "/d/N.h5", "a_n.png")}
            ),
            "b": _row("B", {"balls": _result(0.25, 40, None, "b_balls.png")}),
        },
        ["evsort experiment table2 --balls balls.h5 --beans beans.h5", "evsort experiment table2 --beans /d/N.h5"],
    )
    new = _write_run(
        tmp_path / "new",
        {"a": _row("A", {"balls": _result(0.88, 200, "/d/B.h5", "new_a.png", ci95=[0.8, 0.9])})},
        ["evsort experiment table2 --balls /d/B.h5 --only a"],
    )
    out = tmp_path / "out"
    out.mkdir()
    merged = assemble(out, "table2", [str(old), str(new)], note="## Note\n\nthe sets")
    assert merged["commands"] == [
        "evsort experiment table2 --beans /d/N.h5",
        "evsort experiment table2 --balls /d/B.h5 --only a",
    ]
    assert merged["rows"]["a"]["ours"]["balls"]["accuracy"] == 0.88  # the later run's result
    assert merged["rows"]["a"]["ours"]["beans"]["accuracy"] == 0.9  # kept from the earlier run
    assert merged["rows"]["b"]["ours"] == {}  # its only result had no data-set file
    # no interval recorded: Wilson from 108 / 120 right; the recorded one is kept as it is
    lo, hi = merged["rows"]["a"]["ours"]["beans"]["ci95"]
    assert (round(100 * lo, 2), round(100 * hi, 2)) == (83.33, 94.19)
    assert merged["rows"]["a"]["ours"]["balls"]["ci95"] == [0.8, 0.9]
    md = (out / "table2.md").read_text()
    assert "| A | c | 90.00 | 88.00 (80.0–90.0) | 99.00 | 90.00 (83.3–94.2) |" in md
    assert "| B | c | 90.00 | – | 99.00 | – |" in md
    assert "balls.h5 --beans beans.h5" not in md
    assert md.rstrip().endswith("the sets")
    assert (out / "new_a.png").read_bytes() == b"png"  # copied from the run outside OUT_DIR
    assert json.loads((out / "table2.json").read_text())["rows"]["a"]["ours"]["balls"]["accuracy"] == 0.88


def test_a_named_source_files_its_results_under_that_column_with_the_scenes_paper_figure(tmp_path, assemble):
    out = tmp_path / "results"
    run = _write_run(
        out / "balls_gc600",
        {"a": _row("A", {"balls": _result(0.5, 120, None, "a.png")})},
        ["evsort experiment table1 --balls /x/gc.h5"],
    )
    merged = assemble(out, "table1", [f"{run}=balls_gc600"])
    res = merged["rows"]["a"]["ours"]["balls_gc600"]
    assert res["dataset"] == "balls_gc600" and res["png"] == "balls_gc600/a.png"  # linked where it is
    assert merged["rows"]["a"]["paper"]["balls_gc600"] == 90.0
    assert merged["commands"] == ["evsort experiment table1 --balls /x/gc.h5"]
    assert "| balls_gc600: paper % | balls_gc600: ours % |" in (out / "table1.md").read_text()
