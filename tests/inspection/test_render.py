"""Accumulation images: event frame, time surface, recency image, rate histogram."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.events import Events
from evsort.inspection.render import (
    BACKGROUND,
    OFF_COLOUR,
    ON_COLOUR,
    FrameAccumulator,
    rate_histogram,
    recency_image,
)


def ev(t, x, y, p, w=8, h=6):
    return Events(
        np.asarray(t, np.int64), np.asarray(x, np.uint16), np.asarray(y, np.uint16), np.asarray(p, np.int8), w, h
    )


def test_event_frame_colours_by_polarity_and_window():
    acc = FrameAccumulator(8, 6, accumulation_us=100)
    acc.add(ev([10, 20, 30, 40], [1, 2, 2, 2], [1, 3, 3, 3], [1, -1, -1, 1]))
    img = acc.render("events")
    assert img.shape == (6, 8, 3) and img.dtype == np.uint8
    assert tuple(img[0, 0]) == BACKGROUND
    # (1, 1) one ON event: towards the ON colour; (2, 3): two OFF beat one ON
    assert np.argmax(img[1, 1]) == np.argmax(ON_COLOUR)
    assert np.argmax(img[3, 2]) == np.argmax(OFF_COLOUR)
    assert acc.window_count() == 4
    acc.set_time(125)  # events at 10 and 20 fall out of (25, 125]
    assert acc.window_count() == 2
    assert tuple(acc.render("events")[1, 1]) == BACKGROUND
    acc.set_time(1000)
    assert acc.window_count() == 0 and not acc.counts()[0].any()


def test_recency_is_255_exp_minus_dt_over_tau():
    last = np.array([1000, 900, 0, np.iinfo(np.int64).min // 2], np.int64)
    img = recency_image(last, 1000, 100.0, 4, 1)
    expect = np.floor(255 * np.exp(-np.array([0, 100, 1000]) / 100.0)).astype(np.uint8)
    assert list(img[0, :3]) == list(expect)
    assert img[0, 3] == 0  # never fired


def test_time_surface_keeps_the_latest_polarity_and_decays():
    acc = FrameAccumulator(4, 1, accumulation_us=50)
    acc.add(ev([0, 10], [0, 0], [0, 0], [1, -1], 4, 1))
    ts = acc.render("time_surface")
    assert tuple(ts[0, 0]) == OFF_COLOUR  # the last event there was OFF, just now
    assert tuple(ts[0, 1]) == BACKGROUND
    acc.set_time(10 + 50)
    faded = acc.render("time_surface")[0, 0].astype(int)
    want = np.array(BACKGROUND) + (np.array(OFF_COLOUR) - np.array(BACKGROUND)) * np.exp(-1)
    assert np.abs(faded - want).max() <= 1


def test_frames_and_unknown_mode():
    acc = FrameAccumulator(4, 3)
    assert acc.render("frame").shape == (3, 4) and not acc.render("frame").any()
    acc.add_frame(np.full((3, 4), 7, np.uint8), 5)
    assert acc.render("frame")[0, 0] == 7
    with pytest.raises(ValueError, match="unknown view"):
        acc.render("nope")


def test_clear_forgets_everything():
    acc = FrameAccumulator(4, 1, accumulation_us=1000)
    acc.add(ev([5], [1], [0], [1], 4, 1))
    acc.clear()
    assert acc.t_now is None and acc.window_count() == 0 and not acc.render("recency").any()


def test_rate_histogram_counts_per_bin_and_ignores_outside():
    t = np.array([0, 5, 9, 10, 25, 99, 100, -1])
    h = rate_histogram(t, 0, 10, 10)
    assert list(h) == [3, 1, 1, 0, 0, 0, 0, 0, 0, 1]
    rate_histogram(np.array([1]), 0, 10, 10, out=h)
    assert h[0] == 4
