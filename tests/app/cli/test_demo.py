"""``evsort demo``: the whole pipeline with the bundled models on the bundled recordings."""

import pytest

from evsort.app.cli.main import main
from evsort.datasets import demo
from evsort.inspection.errors import ConfigError
from evsort.inspection.sinks import read_csv_rows


def _models_present() -> bool:
    try:
        return all(demo.model_path(s).exists() for s in demo.names())
    except ConfigError:
        return False


pytestmark = pytest.mark.skipif(not _models_present(), reason="bundled demo models not built")


def test_demo_sorts_both_scenes_and_writes_results_and_report(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out-dir", str(out)]) == 0
    text = capsys.readouterr().out
    rows = read_csv_rows(out / "results.csv")
    recs = {r["recording"] for r in rows}
    assert recs == {str(demo.path("conveyor")), str(demo.path("freefall"))}
    assert all(r["decision"] in ("eject", "pass", "unsure", "late", "off_bar", "no_crossing") for r in rows)
    assert sum(r["recording"] == str(demo.path("conveyor")) for r in rows) == 6
    report = (out / "report.html").read_text()
    assert "Confusion" in report and "eject-time error" in report and "<svg" in report
    for scene in demo.names():
        assert f"evsort gui {demo.path(scene)} --config {out / (scene + '.toml')}" in text
        assert (out / f"{scene}.toml").exists()


def test_demo_unknown_scene(tmp_path):
    assert main(["demo", "--scene", "nowhere", "--out-dir", str(tmp_path)]) == 2
