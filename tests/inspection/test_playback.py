"""The Qt-free player model: step, seek both ways, look-ahead, edits, end of stream."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.io import open_recording
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.playback import Playback
from evsort.inspection.synthetic_recording import write_synthetic


@pytest.fixture(scope="module")
def noise_file(tmp_path_factory):
    # 0.2 s of uniform noise at 1 Mev/s
    return write_synthetic(tmp_path_factory.mktemp("pb") / "noise.h5", 200_000, width=64, height=48, rate_hz=1e6)


def make(path, **kw):
    pipe = Pipeline.from_toml('[pipeline]\nname = "t"\npacket_us = 500\n[[stage]]\nuse = "refractory"\n')
    return Playback(lambda: open_recording(path), pipe, accumulation_us=5_000, lookahead_us=20_000, **kw)


def raw_between(path, t0, t1):
    ev = open_recording(path).read_all().events
    return int(((ev.t > t0) & (ev.t <= t1)).sum())


def test_step_shows_one_packet_and_runs_ahead(noise_file):
    pb = make(noise_file)
    t1 = pb.step()
    t2 = pb.step()
    assert t2 - t1 == 500
    assert pb.t_processed >= t2 + pb.lookahead_us
    assert pb.raw_events_in_window() == raw_between(noise_file, t2 - 5000, t2)
    assert pb.accumulator.window_count() <= pb.raw_events_in_window()


def test_seek_backwards_gives_the_same_picture(noise_file):
    pb = make(noise_file)
    t = pb.t_first if pb.t_first is not None else pb.step()
    target = pb.t_first + 120_000
    pb.seek(target)
    on1, off1 = pb.accumulator.counts()
    raw1 = pb.raw_events_in_window()
    pb.seek(pb.t_first + 30_000)  # back
    assert pb.t_display == pb.t_first + 30_000
    pb.seek(target)
    on2, off2 = pb.accumulator.counts()
    assert np.array_equal(on1, on2) and np.array_equal(off1, off2)
    assert raw1 == pb.raw_events_in_window() == raw_between(noise_file, target - 5000, target)
    assert t is not None


def test_an_edit_redraws_the_same_time_with_new_settings(noise_file):
    pb = make(noise_file)
    pb.step()
    target = pb.t_first + 100_000
    pb.seek(target)
    before = pb.accumulator.window_count()
    pb.pipeline.set("refractory", "period_us", 50_000)
    pb.changed()
    assert pb.t_display == target
    assert pb.accumulator.window_count() < before
    assert pb.raw_events_in_window() == raw_between(noise_file, target - 5000, target)


def test_the_end_of_the_stream_is_not_passed(noise_file):
    pb = make(noise_file)
    pb.step()
    t_last = open_recording(noise_file).read_all().events.t[-1]
    t = pb.advance_to(pb.t_first + 10_000_000)
    assert pb.ended and t <= t_last + 500
    assert pb.meters().rows[0][2] == 200_000  # the source delivered every event


def test_seeking_past_the_end_shows_the_last_window(noise_file):
    pb = make(noise_file)
    t_last = int(open_recording(noise_file).read_all().events.t[-1])
    t = pb.seek(t_last + 1_000_000)
    assert t_last <= t <= t_last + 500
    assert pb.raw_events_in_window() == raw_between(noise_file, t - 5000, t) > 0
