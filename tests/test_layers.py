"""The layers are a contract: which package may import which, and Qt only in the desktop program.

The import graph is read from the source (every ``import``/``from`` statement, those inside
functions included, relative ones resolved), so a lazy import cannot slip past the rule.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("inspection", "plugins", "datasets", "app")

#: package -> the evsort packages it may import (itself always)
ALLOWED: dict[str, set[str]] = {
    "inspection": set(),  # the engine stands alone
    "plugins": {"inspection"},  # built-in stages use the engine's public protocol, as third parties do
    "datasets": {"inspection", "plugins"},  # data-set builders may run the built-in stages
    "app": {"inspection", "plugins", "datasets"},  # front ends and benchmarks
}
#: third-party modules only one sub-package may import
ONLY_IN = {"PySide6": "evsort.app.gui", "pyqtgraph": "evsort.app.gui", "shiboken6": "evsort.app.gui"}


def module_name(path: Path, root: Path = REPO) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = ["evsort", *rel.parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, root: Path = REPO) -> list[tuple[int, str]]:
    """``(line, absolute module name)`` of every import in ``path``."""
    me = module_name(path, root)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append((node.lineno, target))
    return out


def violations(root: Path = REPO) -> list[str]:
    """Every import that breaks :data:`ALLOWED` or :data:`ONLY_IN`, as ``file:line: message``."""
    bad = []
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            for line, target in imports_of(path, root):
                where = f"{path.relative_to(root)}:{line}"
                parts = target.split(".")
                if parts[0] == "evsort" and len(parts) > 1 and parts[1] in PACKAGES:
                    if parts[1] != pkg and parts[1] not in ALLOWED[pkg]:
                        bad.append(f"{where}: {pkg}/ imports evsort.{parts[1]} (allowed: {sorted(ALLOWED[pkg])})")
                owner = ONLY_IN.get(parts[0])
                me = module_name(path, root)
                if owner and not (me == owner or me.startswith(owner + ".")):
                    bad.append(f"{where}: imports {parts[0]} outside {owner}")
    return bad


def test_the_packages_keep_their_layers():
    assert violations() == []


def test_an_upward_import_is_caught(tmp_path):
    """The checker itself: an engine module importing a plugin lazily, and Qt in the CLI, both fail."""
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "inspection" / "io").mkdir()
    (tmp_path / "inspection" / "io" / "__init__.py").write_text("from ..events import Events\n")
    (tmp_path / "inspection" / "calib.py").write_text(
        "def f():\n    from evsort.plugins.filters import HotPixelMask\n    return HotPixelMask\n"
    )
    (tmp_path / "app" / "cli.py").write_text("from PySide6.QtWidgets import QApplication\nfrom . import gui\n")
    (tmp_path / "plugins" / "stage.py").write_text("from ..datasets import demo\nfrom evsort.inspection import st\n")
    found = violations(tmp_path)
    assert found == [
        "inspection/calib.py:2: inspection/ imports evsort.plugins (allowed: [])",
        "plugins/stage.py:1: plugins/ imports evsort.datasets (allowed: ['inspection'])",
        "app/cli.py:1: imports PySide6 outside evsort.app.gui",
    ]
    assert imports_of(tmp_path / "inspection" / "io" / "__init__.py", tmp_path) == [(1, "evsort.inspection.events")]


def test_ruff_finds_nothing():
    """pyflakes, import order, pycodestyle errors and lines ≤ 120 characters (pyproject's [tool.ruff])."""
    import subprocess

    ruff = Path(sys.executable).with_name("ruff")
    if not ruff.exists():
        pytest.fail("ruff is missing: install the dev extra (bash packaging/setup.sh dev)")
    res = subprocess.run([str(ruff), "check", "--no-cache", str(REPO)], capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr
