"""``evsort demo``: the README's main job — the whole pipeline on the bundled recordings with the bundled models.

For each bundled scene: filters, tracker, classifier (the bundled HATS + linear
SVM model), sorter; the objects' rows go to ``OUT_DIR/results.csv``, the score
against the recording's ground truth and the figures (objects per class and
decision, events/s, real-time factor, latencies) are printed, and
``OUT_DIR/report.html`` shows counts, the confusion matrix, the eject-time error
and latency histograms. The pipeline each scene ran is saved beside them, and
the command that opens the same recording with it in the GUI is printed.
"""

from __future__ import annotations

from pathlib import Path

import typer


def run_demo(scenes: list[str], out_dir: Path, model_for=None, console=None) -> dict:
    """Run the demo; returns ``{scene: {"rows", "score", "summary", "pipeline"}}``."""
    from evsort.datasets import demo as bundled
    from evsort.inspection.batch import classify_recording, prepare_pipeline, summarize
    from .sorting_cli import score_table, summary_table
    from evsort.inspection.errors import ConfigError
    from evsort.inspection.sinks import CsvSink
    from evsort.inspection.sorting_report import write_report
    from evsort.inspection.sorting_sim import SortingSimulator, load_truth
    from rich.console import Console

    con = console or Console()
    model_for = model_for or bundled.model_path
    out_dir.mkdir(parents=True, exist_ok=True)
    done = {}
    for name in scenes:
        if name not in bundled.names():
            raise ConfigError(f"unknown demo scene {name!r}; choose one of {', '.join(bundled.names())}")
        rec = bundled.path(name)
        model = model_for(name)
        pipe = prepare_pipeline(name, (), model)
        pipe_file = out_dir / f"{name}.toml"
        pipe.save(pipe_file)
        con.rule(f"[bold]{name}[/]: {rec.name}, model {Path(model).name}")
        con.print("pipeline: " + " → ".join(s.id for s in pipe.enabled_steps()))
        res = classify_recording(str(rec), pipe.to_spec(), str(pipe.base_dir) if pipe.base_dir else None)
        if not res.ok:
            raise ConfigError(f"demo {name}: {res.error}")
        summ = summarize([res])
        truth = load_truth(bundled.truth_path(name))
        score = SortingSimulator.from_sorter_config(truth, pipe.step("eject").stage.config).score(res.rows)
        con.print(summary_table(summ, f"{summ['objects']} objects"))
        con.print(score_table(score))
        done[name] = {"rows": res.rows, "score": score, "summary": summ, "pipeline": pipe_file, "recording": rec}
    csv = CsvSink(out_dir / "results.csv")
    for d in done.values():
        csv.write(None, d["rows"])
    csv.close()
    report = write_report(out_dir / "report.html",
                          [{"name": n, "rows": d["rows"], "score": d["score"], "summary": d["summary"]} for n, d in done.items()],
                          "evsort demo")
    con.rule()
    con.print(f"results: {out_dir / 'results.csv'}\nreport:  {report}")
    for name, d in done.items():
        con.print(f"open {name} in the GUI:  evsort gui {d['recording']} --config {d['pipeline']}")
    return done


def register(app: typer.Typer) -> None:
    @app.command("demo")
    def demo(
        scene: str | None = typer.Option(None, "--scene", help="Only this scene (freefall or conveyor)."),
        out_dir: Path = typer.Option(Path("evsort-demo"), "--out-dir", help="Where results.csv, report.html and the pipelines go."),
    ):
        """Sort the objects of the bundled demo recordings with the bundled models; score, report, GUI command."""
        from evsort.datasets import demo as bundled

        run_demo([scene] if scene else list(bundled.names()), out_dir)
