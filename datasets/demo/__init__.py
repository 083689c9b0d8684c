"""Bundled demo recordings, one per synthetic scene, made by :mod:`.make_demo`.

``path("freefall")`` and ``path("conveyor")`` give the AEDAT4 files (events and
APS frames); ``truth_path(name)`` their ground truth (``.truth.json``). They are
short (well under 2 s) and small enough to ship with the package; the README's
main command, the tests and the GUI's first run read them.
"""

from __future__ import annotations

from pathlib import Path

from evsort.inspection.errors import ConfigError

HERE = Path(__file__).resolve().parent

#: Scene name → file name of its demo recording.
FILES = {"freefall": "freefall_demo.aedat4", "conveyor": "conveyor_demo.aedat4"}


def path(name: str) -> Path:
    """The demo recording of scene ``name`` (``"freefall"`` or ``"conveyor"``).

    Raises
    ------
    ConfigError
        Unknown name, or the file is missing from this installation.
    """
    try:
        p = HERE / FILES[name]
    except KeyError:
        raise ConfigError(f"no demo recording {name!r}; choose one of {', '.join(FILES)}") from None
    if not p.exists():
        raise ConfigError(f"demo recording {p} is missing; rebuild it with `python -m evsort.datasets.demo.make_demo`")
    return p


def truth_path(name: str) -> Path:
    """The ground truth (``.truth.json``) of the demo recording of scene ``name``."""
    from ..synthetic import truth_path_for

    return truth_path_for(path(name))


def names() -> tuple[str, ...]:
    return tuple(FILES)


#: Scene name → bundled model (HATS + linear SVM), trained by ``python -m evsort.app.demo_models``.
MODELS = {"freefall": "models/balls_hats_svm.safetensors", "conveyor": "models/beans_hats_svm.safetensors"}


def model_path(name: str) -> Path:
    """The bundled classifier model of scene ``name``."""
    try:
        p = HERE / MODELS[name]
    except KeyError:
        raise ConfigError(f"no demo model for {name!r}; choose one of {', '.join(MODELS)}") from None
    if not p.exists():
        raise ConfigError(f"demo model {p} is missing; train it with `python -m evsort.app.demo_models`")
    return p
