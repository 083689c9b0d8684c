"""The sorting commands: classify (folders, failures, exit code), run (file source to sinks), score-sorting."""

import json
import shutil

import pytest

from evsort.app.cli.sorting_cli import (
    classify_command,
    run_command,
    score_results,
)
from evsort.datasets import demo
from evsort.inspection.batch import prepare_pipeline
from evsort.inspection.errors import ConfigError
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.sinks import read_csv_rows


@pytest.fixture(scope="module")
def sorting_toml(tmp_path_factory):
    """The conveyor preset with the truth_label stand-in classifier in front of its sorter."""
    d = tmp_path_factory.mktemp("cfg")
    pipe = Pipeline.load("conveyor")
    pipe.insert(pipe.index("eject"), "truth_label")
    path = d / "sorting.toml"
    pipe.save(path)
    return path


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("recs")
    for k in range(2):
        shutil.copy(demo.path("conveyor"), d / f"belt{k}.aedat4")
        shutil.copy(demo.truth_path("conveyor"), d / f"belt{k}.truth.json")
    (d / "zz_broken.aedat4").write_bytes(b"not a recording")
    return d


def test_prepare_pipeline_switches_the_sorter_on_only_with_a_classifier(sorting_toml):
    assert not Pipeline.load(str(sorting_toml)).step("eject").enabled
    assert prepare_pipeline(str(sorting_toml)).step("eject").enabled
    assert not prepare_pipeline(str(sorting_toml), ["eject.enabled=false"]).step("eject").enabled
    assert not prepare_pipeline("conveyor").step("eject").enabled  # no classifier: tracking only
    with pytest.raises(ConfigError, match="no such file"):
        prepare_pipeline("conveyor", model="nowhere.safetensors")


def test_prepare_pipeline_inserts_the_stage_a_model_file_names(tmp_path):
    np = pytest.importorskip("numpy")
    from evsort.inspection.models import write_model_file

    model = write_model_file(
        tmp_path / "m.safetensors",
        {"coef": np.zeros((2, 4), np.float32)},
        {"method": "hats_svm", "classes": ["white", "borlotti"], "input": {"roi_size": 90}},
    )
    pipe = prepare_pipeline("conveyor", (), model)
    assert [s.use for s in pipe.enabled_steps()][-2:] == ["hats_svm", "eject"]
    assert pipe.step("hats_svm").config.model == str(model)


def test_classify_a_folder_reports_the_broken_file_and_exits_1(sorting_toml, folder, tmp_path, capsys):
    out, db = tmp_path / "r.csv", tmp_path / "r.sqlite"
    rc = classify_command([folder], str(sorting_toml), None, out, db, 1, "local", None, False, [], True)
    assert rc == 1
    summary = json.loads(capsys.readouterr().out)
    assert summary["objects"] == 12 and summary["recordings"] == 3
    assert [f["recording"] for f in summary["failed"]] == [str(folder / "zz_broken.aedat4")]
    assert summary["real_time_factor"] > 0 and summary["processing_latency_us"]["p99"] > 0
    rows = read_csv_rows(out)
    assert len(rows) == 12 and {r["recording"] for r in rows} == {str(folder / f"belt{k}.aedat4") for k in range(2)}


def test_run_a_file_source_writes_every_sink_and_scores(sorting_toml, folder, tmp_path, capsys):
    rec = folder / "belt0.aedat4"
    csv, jl = tmp_path / "live.csv", tmp_path / "live.jsonl"
    rc = run_command(str(rec), str(sorting_toml), None, [str(csv), str(jl)], [], 1.0, 1.0)
    assert rc == 0
    assert "6 decisions" in capsys.readouterr().err
    rows = read_csv_rows(csv)
    assert len(rows) == 6 and len(jl.read_text().splitlines()) == 6
    score = score_results(csv, folder / "belt0.truth.json", str(sorting_toml), None)
    assert score.correct == score.truth_objects == 6
    assert score.eject_time_error_us["abs_max"] < 500


def test_score_needs_a_recording_when_the_file_holds_several(sorting_toml, folder, tmp_path):
    out = tmp_path / "r.csv"
    classify_command(
        [folder / "belt0.aedat4", folder / "belt1.aedat4"],
        str(sorting_toml),
        None,
        out,
        None,
        1,
        "local",
        None,
        False,
        [],
        True,
    )
    with pytest.raises(ConfigError, match="pick one with --recording"):
        score_results(out, demo.truth_path("conveyor"), str(sorting_toml), None)
    s = score_results(out, demo.truth_path("conveyor"), str(sorting_toml), "belt1.aedat4")
    assert s.matched == 6


def test_classify_and_run_write_the_sink_stages_of_the_pipeline_file(sorting_toml, folder, tmp_path, capsys):
    pipe = Pipeline.load(str(sorting_toml))
    pipe.append("csv_sink", {"path": str(tmp_path / "staged.csv")})
    pipe.append("jsonl_sink", {"path": str(tmp_path / "no_dir" / "x.jsonl")}, id="broken")
    toml = tmp_path / "with_sinks.toml"
    pipe.save(toml)
    recs = [folder / "belt0.aedat4", folder / "belt1.aedat4"]
    out = tmp_path / "r.csv"
    assert classify_command(recs, str(toml), None, out, None, 1, "local", None, False, [], True) == 0
    assert "broken (jsonl_sink) failed" in capsys.readouterr().err
    assert read_csv_rows(tmp_path / "staged.csv") == read_csv_rows(out)  # the stage got every row, once
    live = tmp_path / "staged.csv"
    assert run_command(str(recs[0]), str(toml), None, [], [], 1.0, 1.0) == 0
    captured = capsys.readouterr()
    assert captured.out == ""  # the pipeline names its sinks: no default stdout
    assert len(read_csv_rows(live)) == 6
