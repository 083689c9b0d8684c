"""One table from the rows of several ``evsort experiment`` runs: ``table1.md`` / ``table2.md`` at size.

``python docs/results/assemble.py OUT_DIR TABLE SOURCE[=NAME] ... [--note NOTE.md]`` reads each SOURCE (a
``tableN.json`` written by ``evsort experiment``) and writes ``OUT_DIR/TABLE.json`` and ``OUT_DIR/TABLE.md`` the way
``evsort experiment`` does (NOTE.md appended). A later source's result replaces an earlier one for the same row and
data set. Runs were made in separate folders because two trainings at once cannot share one ``tableN.json``.

Only results whose data set is known are kept: the run recorded the data-set file, or the source is given as
``SOURCE=NAME``, which files all of its results under the column NAME (e.g. ``balls_gc600``) with the paper's figure
of the scene the name starts with. The first session's runs on 200 balls / 40 beans recorded no file and drop out;
a row left with no result stays, its cells "–". Commands are kept when they name only kept data-set files (or come
from a ``=NAME`` source). A missing 95 % Wilson interval (older runs) is computed from the accuracy and the number
of test samples. A confusion PNG of a source outside OUT_DIR is copied into it.
"""

from __future__ import annotations

import json
import shlex
import shutil
import sys
from pathlib import Path

from evsort.datasets.experiment import _write
from evsort.plugins.classifiers.evaluation import wilson_interval


def _named_files(command: str) -> set[str]:
    words = shlex.split(command)
    return {words[i + 1] for i, w in enumerate(words[:-1]) if w in ("--balls", "--beans")}


def _place_png(source_dir: Path, png: str, out_dir: Path) -> str:
    """The confusion PNG's path from ``out_dir``: a source inside it is linked where it is, one outside copied in."""
    source_dir, out_dir = source_dir.resolve(), out_dir.resolve()
    if source_dir.is_relative_to(out_dir):
        return str((source_dir / png).relative_to(out_dir))
    if (source_dir / png).exists():
        shutil.copyfile(source_dir / png, out_dir / png)
    return png


def assemble(out_dir: Path, table: str, sources: list[str], note: str = "") -> dict:
    merged: dict = {"table": table, "rows": {}, "commands": [], "sources": []}
    candidate_commands: list[tuple[str, bool]] = []
    for source in sources:
        path, _, name = source.partition("=")
        run = json.loads(Path(path).read_text())
        merged["sources"].append(source)
        for key, entry in run["rows"].items():
            row = merged["rows"].setdefault(key, {**entry, "ours": {}, "paper": dict(entry["paper"])})
            for set_name, res in entry["ours"].items():
                if name:
                    scene = "beans" if name.startswith("beans") else "balls"
                    row["paper"][name] = entry["paper"].get(scene)
                    res = {**res, "dataset": res.get("dataset") or name}
                    set_name = name
                if not res.get("dataset"):
                    continue
                res = {**res, "png": _place_png(Path(path).parent, res["png"], out_dir)}
                if not res.get("ci95"):
                    right = round(res["accuracy"] * res["samples"])
                    res = {**res, "ci95": list(wilson_interval(right, res["samples"]))}
                row["ours"][set_name] = res
        candidate_commands += [(c, bool(name)) for c in run.get("commands", []) if c]
    files = {res["dataset"] for entry in merged["rows"].values() for res in entry["ours"].values()}
    for command, named in candidate_commands:
        if (named or _named_files(command) <= files) and command not in merged["commands"]:
            merged["commands"].append(command)
    _write(out_dir, table, merged, {}, {})
    if note:
        md = out_dir / f"{table}.md"
        md.write_text(md.read_text() + "\n" + note.strip() + "\n")
    return merged


if __name__ == "__main__":
    args = sys.argv[1:]
    note = ""
    if "--note" in args:  # a markdown file appended to the table (what the data sets and columns are)
        i = args.index("--note")
        note = Path(args[i + 1]).read_text()
        del args[i : i + 2]
    if len(args) < 3:
        sys.exit(__doc__.split("\n\n")[1])
    assemble(Path(args[0]), args[1], args[2:], note)
