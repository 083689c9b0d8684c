"""How the window draws cheaply: RGB32 pictures, a coalesced timeline cursor, one-path rate curve, a frozen heap."""

from __future__ import annotations

import gc

import numpy as np
import pytest


def test_to_rgb32_packs_every_image_type_as_opaque_0xffrrggbb():
    from evsort.app.gui.frame_image import to_rgb32

    rgb = np.array([[[10, 20, 30], [255, 0, 128]]], np.uint8)
    assert to_rgb32(rgb).tolist() == [[0xFF0A141E, 0xFFFF0080]]
    grey = np.array([[0, 7, 255]], np.uint8)
    assert to_rgb32(grey).tolist() == [[0xFF000000, 0xFF070707, 0xFFFFFFFF]]
    # other integer frames stretch over their type's range, floats over their own min..max
    assert to_rgb32(np.array([[0, 65535]], np.uint16)).tolist() == [[0xFF000000, 0xFFFFFFFF]]
    assert to_rgb32(np.array([[-1.0, 3.0]], np.float32)).tolist() == [[0xFF000000, 0xFFFFFFFF]]
    assert to_rgb32(np.full((2, 3), 5.0)).shape == (2, 3)  # a flat float image: no division by zero


def test_the_frame_item_paints_exactly_the_pixels_given(qapp):
    from PySide6.QtGui import QImage, QPainter

    from evsort.app.gui.frame_image import FrameItem, to_rgb32

    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (5, 7, 3)).astype(np.uint8)
    item = FrameItem()
    item.set_pixels(to_rgb32(rgb))
    assert (item.boundingRect().width(), item.boundingRect().height()) == (7, 5)
    target = QImage(7, 5, QImage.Format_RGB32)
    target.fill(0)
    painter = QPainter(target)
    item.paint(painter, None)
    painter.end()
    for y in range(5):
        for x in range(7):
            r, g, b = (int(v) for v in rgb[y, x])
            assert target.pixel(x, y) == 0xFF000000 | r << 16 | g << 8 | b, (x, y)


def test_the_window_shows_the_players_picture_as_packed_in_its_thread(window, freefall_demo):
    from evsort.app.gui.frame_image import to_rgb32

    assert window.open_file(freefall_demo[0])
    vf = window.wait_frame()
    assert vf is not None and vf.rgb32 is not None
    np.testing.assert_array_equal(vf.rgb32, to_rgb32(vf.image))
    shown = window.view.image.qimage()
    assert (shown.width(), shown.height()) == (vf.image.shape[1], vf.image.shape[0])
    y, x = np.argwhere(vf.image.sum(axis=2) > 0)[0]  # an event pixel
    assert shown.pixel(int(x), int(y)) == int(vf.rgb32[y, x])


def test_the_timeline_cursor_moves_at_most_every_cursor_s_and_ends_at_the_last_time(qtbot):
    from evsort.app.gui.views import CURSOR_S, Timeline

    tl = Timeline()
    qtbot.addWidget(tl)
    tl.set_rate(1_000_000, 1000, np.ones(3000))
    tl.set_time(1_500_000)
    assert tl.cursor_s() == pytest.approx(0.5)  # the first move is at once
    tl.set_time(1_600_000)
    tl.set_time(1_700_000)
    assert tl.cursor_s() == pytest.approx(0.5)  # within CURSOR_S: waits
    qtbot.waitUntil(lambda: tl.cursor_s() == pytest.approx(0.7), timeout=int(CURSOR_S * 1000) + 2000)


def test_the_rate_curve_is_one_closed_step_outline(qtbot):
    from evsort.app.gui.rate_curve import step_outline
    from evsort.app.gui.views import Timeline

    x, y = step_outline(np.array([0.0, 1.0, 2.0]), np.array([3.0, 5.0]))
    assert x.tolist() == [0, 0, 1, 1, 2, 2] and y.tolist() == [0, 3, 3, 5, 5, 0]
    tl = Timeline()
    qtbot.addWidget(tl)
    tl.set_rate(0, 1000, np.array([2, 4, 0, 6]))  # events per 1 ms bin
    edges, rate = tl.curve.getData()
    assert edges.tolist() == pytest.approx([0, 0.001, 0.002, 0.003, 0.004]) and rate.tolist() == [2e3, 4e3, 0, 6e3]
    r = tl.curve.boundingRect()
    assert (r.left(), r.right(), r.top(), r.bottom()) == pytest.approx((0, 0.004, 0, 6e3))


def test_round_up_and_the_timeline_ranges_while_the_scan_grows(qtbot):
    from evsort.app.gui.views import RATE_STEPS, Timeline, round_up

    assert [round_up(v) for v in (0, 0.03, 0.7, 1.0, 1.3, 2.2, 7.0)] == pytest.approx([1, 0.05, 1, 1, 2, 5, 10])
    assert round_up(2.3e6, RATE_STEPS) == pytest.approx(2.5e6)
    tl = Timeline()
    qtbot.addWidget(tl)
    vb = tl.getPlotItem().vb

    def x_end():
        return vb.state["viewRange"][0][1]

    tl.set_rate(0, 1000, np.full(1300, 5), partial=True)  # 1.3 s read so far: the axis ends at 2 s
    assert 2.0 <= x_end() <= 2.03
    tl.set_rate(0, 1000, np.full(1900, 5), partial=True)  # still within 2 s: the range did not change
    assert 2.0 <= x_end() <= 2.03
    tl.set_rate(0, 1000, np.full(2400, 5))  # done: the exact length
    assert 2.4 <= x_end() <= 2.43
    tl.known_duration_s = 3.0  # a header told the length: it holds from the first part on
    tl.set_rate(0, 1000, np.full(500, 5), partial=True)
    assert 3.0 <= x_end() <= 3.04


def test_the_heap_is_frozen_once_after_the_first_recording(window, freefall_demo):
    from evsort.app.gui import main_window

    assert window.open_file(freefall_demo[0])
    assert main_window._HEAP_FROZEN and gc.get_freeze_count() > 0
    frozen = gc.get_freeze_count()
    garbage = [[k] for k in range(1000)]  # new objects: a second call freezes nothing more
    main_window.freeze_heap_once()
    assert gc.get_freeze_count() == frozen
    del garbage


def test_empty_scatter_overlays_are_hidden_and_unchanged_hot_pixels_are_not_laid_out_again(qtbot):
    from evsort.app.gui.views import EventView

    view = EventView()
    qtbot.addWidget(view)
    view.set_hot_pixels(None)
    assert not view.hot.isVisible()
    xy = np.array([[3, 4], [10, 2]])
    view.set_hot_pixels(xy)
    assert view.hot.isVisible() and len(view.hot.data) == 2
    laid_out = view.hot.data
    view.set_hot_pixels(xy.copy())
    assert view.hot.data is laid_out  # the same pixels: the scatter was left alone
    view.overlays_on["hot_pixels"] = False
    view.set_hot_pixels(xy)
    assert not view.hot.isVisible()
    sorter = {"p0": (0.0, 50.0), "p1": (100.0, 50.0), "nozzles": np.array([[10.0, 50.0], [20.0, 50.0]]),
              "pulse_us": 1000, "id": "eject"}
    view.set_sorters([sorter], [(0, (1,))])
    assert view.nozzle_bar.isVisible() and view.firing.isVisible() and view.firing_nozzles == [1]
    view.set_sorters([sorter], [])
    assert not view.firing.isVisible() and view.nozzle_bar.isVisible()
    view.set_sorters([], [])
    assert not view.nozzle_bar.isVisible()
    view.set_sorters([sorter], [])  # back: the bar is drawn again
    assert view.nozzle_bar.isVisible() and len(view.nozzle_bar.data) == 2
