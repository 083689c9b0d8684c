"""Make ``DEST/evsort/<folder>`` links to the repository's top-level folders.

The folders install as ``evsort.<folder>`` through setup.py's ``package_dir`` and
setuptools' editable import hook, which type checkers and IDEs do not run. Pointing
them at this tree (mypy: ``MYPYPATH=DEST``; pyright/pylance: ``extraPaths``) lets them
resolve ``evsort.*`` from the files alone::

    python packaging/link_tree.py build/src      # then MYPYPATH=build/src mypy -p evsort
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FOLDERS = ("inspection", "plugins", "datasets", "app")


def link_tree(dest: os.PathLike | str) -> Path:
    """Create (or refresh) the links; return ``DEST``. ``evsort`` stays a namespace package (no ``__init__``)."""
    root = Path(dest).resolve() / "evsort"
    root.mkdir(parents=True, exist_ok=True)
    for folder in FOLDERS:
        link = root / folder
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(REPO / folder, target_is_directory=True)
    return root.parent


if __name__ == "__main__":
    print(link_tree(sys.argv[1] if len(sys.argv) > 1 else REPO / "build" / "src"))
