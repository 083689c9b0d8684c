"""`evsort gui --screenshot`, and the window's rerun actions."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.gui


def test_headless_screenshot(qapp, tmp_path, freefall_demo):
    from PySide6.QtGui import QImage

    from evsort.inspection.cli.main import main

    path, _ = freefall_demo
    out = tmp_path / "shot.png"
    rc = main(["gui", str(path), "--screenshot", str(out), "--at-ms", "60", "--size", "1200x760",
               "--settings", str(tmp_path / "s.ini")])
    assert rc == 0
    img = QImage(str(out))
    assert (img.width(), img.height()) == (1200, 760)
    assert main(["gui", "--screenshot", str(out)]) == 2  # needs a file
    assert main(["gui", str(tmp_path / "none.aedat4"), "--screenshot", str(out), "--settings", str(tmp_path / "s.ini")]) == 2


def test_show_in_rerun_writes_rrd_when_no_viewer_can_open(window, real, monkeypatch):
    import evsort.app.rerun_actions as ra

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
