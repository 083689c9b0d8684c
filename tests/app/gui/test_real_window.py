"""A real window: the GUI under Xvfb on Qt's xcb platform, the screenshot read back from the X server.

The offscreen tests never map a window; this one shows that the program starts on a real display
server (the xcb plugin finds its libraries, the window maps and paints) and that what the server
shows is the recording. Xvfb and the xcb libraries come from ``packaging/setup.sh dev`` (as root
with apt-get); without Xvfb the test skips.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


@pytest.fixture
def xvfb_display():
    """A fresh Xvfb server on a display it picks itself (``-displayfd``): ``":N"``; stopped afterwards."""
    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb, or bash packaging/setup.sh dev as root)")
    read_fd, write_fd = os.pipe()
    server = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1600x1000x24", "-nolisten", "tcp"],
        pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    os.close(write_fd)
    try:
        with os.fdopen(read_fd) as f:
            number = f.readline().strip()  # written once the server accepts clients
        if not number.isdigit():
            err = server.stderr.read().decode(errors="replace") if server.poll() is not None else ""
            pytest.fail(f"Xvfb did not start: {err.strip()[-500:]}")
        yield f":{number}"
    finally:
        server.terminate()
        try:
            server.wait(10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()


def _yellow_pixels(image, x0, y0, x1, y1) -> int:
    """Pixels (every second one) in the box drawn in the view's ON-event yellow (nothing else in the window is)."""
    n = 0
    for y in range(y0, y1, 2):
        for x in range(x0, x1, 2):
            c = image.pixelColor(x, y)
            if c.red() > 180 and c.green() > 130 and c.blue() < 110 and c.red() - c.blue() > 120:
                n += 1
    return n


def test_the_window_shows_the_recording_on_a_real_x_server(xvfb_display, tmp_path, freefall_demo):
    from PySide6.QtGui import QImage

    path, _ = freefall_demo
    out = tmp_path / "real.png"
    env = dict(os.environ, DISPLAY=xvfb_display, QT_QPA_PLATFORM="xcb")
    done = subprocess.run(
        [sys.executable, "-m", "evsort.app", "gui", str(path), "--screenshot", str(out), "--at-ms", "300",
         "--from-screen", "--size", "1400x900", "--settings", str(tmp_path / "settings.ini")],
        env=env, capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    image = QImage(str(out))
    assert (image.width(), image.height()) == (1400, 900)
    # the grey window chrome and panels: far from a black (unmapped or unpainted) image
    lit = sum(image.pixelColor(x, y).lightness() > 60 for y in range(0, 900, 10) for x in range(0, 1400, 10))
    assert lit > 0.3 * 140 * 90
    # the ball falling through the view at 300 ms, drawn in the event colours, left of the side panels
    assert _yellow_pixels(image, 0, 0, 870, 680) > 300
