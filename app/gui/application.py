"""The one QApplication of the desktop program."""

from __future__ import annotations

import os
import sys


def qt_application(headless: bool):
    """The running QApplication, created on first use (offscreen when ``headless``)."""
    if headless:
        os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName("evsort")
    app.setOrganizationName("evsort")
    return app
