"""Fixtures of the GUI tests: a window with throw-away settings, the demo recordings."""

from __future__ import annotations

import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")


@pytest.fixture
def window(qtbot, tmp_path):
    """A main window whose settings live in a temporary ini file; closed (threads stopped) afterwards."""
    from evsort.app.gui.main_window import MainWindow, settings_for

    win = MainWindow(settings_for(str(tmp_path / "settings.ini")), config="freefall")
    qtbot.addWidget(win)
    win.resize(1200, 800)
    win.show()
    yield win
    win.close()


@pytest.fixture(scope="session")
def freefall_demo():
    """The bundled free-fall demo recording (balls, hot pixels, APS frames) and its ground truth."""
    from evsort.datasets import demo

    return demo.path("freefall"), demo.truth_path("freefall")
