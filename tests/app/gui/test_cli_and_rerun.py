"""`evsort gui --screenshot`, and the window's rerun actions."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.gui


def test_headless_screenshot(qapp, tmp_path, freefall_demo):
    from PySide6.QtGui import QImage

    from evsort.app.cli.main import main

    path, _ = freefall_demo
    out = tmp_path / "shot.png"
    rc = main(["gui", str(path), "--screenshot", str(out), "--at-ms", "60", "--size", "1200x760",
               "--settings", str(tmp_path / "s.ini")])
    assert rc == 0
    img = QImage(str(out))
    assert (img.width(), img.height()) == (1200, 760)
    assert main(["gui", "--screenshot", str(out)]) == 2  # needs a file
    assert (
        main(["gui", str(tmp_path / "none.aedat4"), "--screenshot", str(out), "--settings", str(tmp_path / "s.ini")])
        == 2
    )


def test_show_in_rerun_writes_rrd_when_no_viewer_can_open(window, real, monkeypatch):
    import evsort.app.gui.rerun_actions as ra

    monkeypatch.delenv("RERUN", raising=False)
    monkeypatch.setattr(ra, "can_spawn_viewer", lambda: False)
    assert window.open_file(real("aedat2/davis240c_IMU_translBoxes.aedat"))
    window.wait_frame()
    window.rerun.show_in_rerun()
    window.rerun.wait()
    window.wait_frame(timeout_ms=300)  # deliver the thread's report
    rrd = window.rerun.last_rrd
    assert rrd is not None and rrd.exists() and rrd.stat().st_size > 0
    assert str(rrd) in window.rerun.last_message
    rrd.unlink()


def test_serve_web_viewer_listens_on_localhost_only(window, real, monkeypatch):
    import socket
    import time
    import urllib.parse

    from evsort.inspection.rerun_log import rerun_binary

    monkeypatch.delenv("RERUN", raising=False)
    if rerun_binary() is None:
        pytest.skip("no rerun viewer program")
    assert window.open_file(real("aedat2/davis240c_IMU_translBoxes.aedat"))
    window.wait_frame()
    window.rerun.serve_web()
    window.rerun.wait()
    window.wait_frame(timeout_ms=300)
    server = window.rerun.server
    assert server is not None and server.poll() is None
    url = window.rerun.last_message.split(": ", 1)[1]
    parts = urllib.parse.urlsplit(url)
    assert parts.hostname == "127.0.0.1"
    deadline = time.time() + 20
    while True:  # the viewer program takes a moment to listen
        try:
            socket.create_connection(("127.0.0.1", parts.port), timeout=1).close()
            break
        except OSError:
            assert time.time() < deadline, "web viewer did not start"
            time.sleep(0.2)
    window.close()  # stops the server
    assert server.poll() is not None
    with pytest.raises(OSError):  # nothing is left listening (no orphaned viewer process)
        socket.create_connection(("127.0.0.1", parts.port), timeout=1).close()


def test_drop_a_file_opens_it(window, real):
    from PySide6.QtCore import QMimeData, QUrl

    path = real("aedat2/davis240c_IMU_translBoxes.aedat")
    mime = QMimeData()
    mime.setUrls([QUrl.fromLocalFile(str(path))])

    class Drop:
        def mimeData(self):
            return mime

    window.dropEvent(Drop())
    assert window.path == str(path)
    assert window.wait_frame() is not None
