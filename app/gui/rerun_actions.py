"""The window's rerun actions: "Show in rerun" and "Serve web viewer" (127.0.0.1 only).

Both log the open recording through a copy of the current pipeline in a
background thread (:mod:`evsort.inspection.rerun_log`), so the player keeps
running. Without a display or viewer program, "Show in rerun" writes an
``.rrd`` file and says where it is.
"""

from __future__ import annotations

import tempfile
import threading
from pathlib import Path

from PySide6.QtCore import QObject, Signal
from PySide6.QtWidgets import QMessageBox

from evsort.inspection.errors import EvsortError
from evsort.inspection.io import open_recording
from evsort.inspection.rerun_log import (
    RerunLogger,
    can_spawn_viewer,
    log_run,
    serve_web_viewer,
    stop_server,
)
from evsort.inspection.runner import Runner

__all__ = ["RerunActions"]


class RerunActions(QObject):
    finished = Signal(str, object)  # (message, error)

    def __init__(self, window):
        super().__init__(window)
        self.window = window
        self.server = None
        self.last_rrd: Path | None = None
        self.last_message: str | None = None
        self._thread: threading.Thread | None = None
        self.finished.connect(self._report)

    def _rrd_path(self) -> Path:
        stem = Path(self.window.path).stem if self.window.path else "evsort"
        return Path(tempfile.gettempdir()) / f"evsort-{stem}.rrd"

    def _start(self, *, spawn: bool, save: Path | None, then=None) -> bool:
        w = self.window
        if w.path is None:
            w.show_error("rerun", "open a recording first")
            return False
        if self._thread is not None and self._thread.is_alive():
            w.statusBar().showMessage("rerun: still logging the previous run")
            return False
        path = w.path
        pipeline = w.pipeline_panel.pipeline.clone()

        def work():
            try:
                reader = open_recording(path)
                logger = RerunLogger(Path(path).name, reader.info.width, reader.info.height, save=save, spawn=spawn)
                log_run(Runner(pipeline), reader, logger)
                msg = then(save) if then else (f"rerun: logged {Path(path).name}" + (f" to {save}" if save else ""))
                self.finished.emit(msg, None)
            except EvsortError as e:
                self.finished.emit("", str(e))
            except Exception as e:
                self.finished.emit("", f"{type(e).__name__}: {e}")

        self._thread = threading.Thread(target=work, name="rerun logging", daemon=True)
        self._thread.start()
        w.statusBar().showMessage("rerun: logging…")
        return True

    def show_in_rerun(self) -> None:
        """Spawn the viewer when one can run here, else write an .rrd and say where."""
        if can_spawn_viewer():
            self._start(spawn=True, save=None)
        else:
            rrd = self._rrd_path()
            self.last_rrd = rrd
            self._start(
                spawn=False,
                save=rrd,
                then=lambda p: (
                    f"No rerun viewer can open here; the recording is saved to {p} (open it with `rerun {p}`)"
                ),
            )

    def serve_web(self) -> None:
        """Log to an .rrd and serve it to browsers on 127.0.0.1."""
        rrd = self._rrd_path()
        self.last_rrd = rrd

        def serve(p):
            self.close()
            self.server, url = serve_web_viewer(p)
            return f"rerun web viewer (this computer only): {url}"

        self._start(spawn=False, save=rrd, then=serve)

    def wait(self, timeout: float = 60.0) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def _report(self, message: str, error) -> None:
        w = self.window
        if error:
            w.show_error("rerun", error)
            return
        self.last_message = message
        w.statusBar().showMessage(message)
        box = QMessageBox(QMessageBox.Information, "rerun", message, QMessageBox.Ok, w)
        box.setModal(False)
        box.setTextInteractionFlags(box.textInteractionFlags())
        box.show()

    def close(self) -> None:
        """Stop a web-viewer server this window started."""
        if self.server is not None:
            stop_server(self.server)
            self.server = None
