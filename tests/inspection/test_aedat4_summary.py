"""The numba-free AEDAT4 summary equals the compiled reader + RecordingStats on every file it accepts,
and declines (None) every file the compiled reader rejects."""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evsort.datasets import demo
from evsort.inspection.aedat4_summary import summarize
from evsort.inspection.errors import EvsortError
from evsort.inspection.events import Events, Frames, Imu, RecordingChunk, Triggers
from evsort.inspection.io.aedat4 import Aedat4Reader, Aedat4Writer
from evsort.inspection.recording_stats import RecordingStats

BINS = (1_000, 10_000, 333)


def _compiled(path) -> tuple[dict, dict]:
    """(reader facts, statistics) the compiled way; raises what the reader raises."""
    with Aedat4Reader(path) as r:
        stats = RecordingStats(BINS).add_all(r.chunks()).summary()
        facts = {"width": r.width, "height": r.height, "streams": list(r.info.streams), "metadata": r.info.metadata,
                 "event_count": r.info.event_count, "repaired": dict(r.repaired)}
    return facts, {k: v for k, v in dataclasses.asdict(stats).items() if k != "chunks"}


def _plain(path) -> tuple[dict, dict] | None:
    s = summarize(path, BINS)
    if s is None:
        return None
    facts = {"width": s.width, "height": s.height, "streams": s.info.streams, "metadata": s.info.metadata,
             "event_count": s.info.event_count, "repaired": s.repaired}
    return facts, {k: v for k, v in dataclasses.asdict(s.stats).items() if k != "chunks"}


def _recording(n=20000, seed=0) -> RecordingChunk:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 2_000_000, n)).astype(np.int64) - 7_000  # negative times bin by floor division
    ev = Events(t, rng.integers(0, 346, n), rng.integers(0, 260, n), np.where(rng.random(n) < 0.3, 1, -1), 346, 260)
    frames = Frames(t[[0, n // 2, n - 1]], rng.integers(0, 256, (3, 260, 346), dtype=np.uint8),
                    np.array([500, 1000, 2000]))
    imu = Imu(np.linspace(t[0], t[-1], 50).astype(np.int64), rng.normal(size=(50, 3)), rng.normal(size=(50, 3)),
              rng.normal(30, 1, 50).astype(np.float32))
    return RecordingChunk(ev, frames, imu, Triggers(t[[10, 20, 30]], np.array([1, 2, 6])))


def _write(path: Path, chunk: RecordingChunk, **kw) -> Path:
    with Aedat4Writer(path, 346, 260, metadata={"camera": "DAVIS346_test"}, **kw) as w:
        half = len(chunk.events) // 2
        w.write(RecordingChunk(chunk.events[:half], chunk.frames, chunk.imu, chunk.triggers))
        w.write(chunk.events[half:])
    return path


@pytest.mark.parametrize("scene", ["freefall", "conveyor"])
def test_the_demo_recordings_give_the_compiled_figures(scene):
    got = _plain(demo.path(scene))
    assert got is not None and got == _compiled(demo.path(scene))
    assert got[1]["events"] > 500_000 and got[1]["frames"] > 0 and got[0]["metadata"]["data_table"] == "present"


@pytest.mark.parametrize(
    "name", ["davis346_trimmed_eventvisionlib_sample.aedat4", "dvxplorer_320x240_tonic_sample.aedat4"]
)
def test_real_files_give_the_compiled_figures(real, name):
    path = real(f"aedat4/{name}")
    got = _plain(path)
    assert got is not None and got == _compiled(path)


@pytest.mark.parametrize("compression", ["lz4", "lz4_high", "zstd", "none"])
def test_every_stream_and_compression_gives_the_compiled_figures(tmp_path, compression):
    path = _write(tmp_path / "rec.aedat4", _recording(), compression=compression, packet_events=3000)
    got = _plain(path)
    assert got is not None and got == _compiled(path)
    assert (got[1]["events"], got[1]["frames"], got[1]["imu"], got[1]["triggers"]) == (20000, 3, 50, 3)


def _events_file(tmp_path, x, t) -> Path:
    path = tmp_path / "raw.aedat4"
    with Aedat4Writer(path, 10, 10, packet_events=2, compression="none") as w:
        w.write(Events(t, x, [1] * len(t), [1, 1, -1, 1], 10, 10))
    return path


def test_an_event_that_breaks_the_rules_is_left_to_the_compiled_reader(tmp_path):
    back = _events_file(tmp_path, [1, 2, 3, 4], [1, 2, 0, 4])  # the third event steps back in time
    with pytest.raises(EvsortError, match="timestamp goes backwards"):
        _compiled(back)
    assert summarize(back) is None
    clean = _events_file(tmp_path, [1, 2, 3, 4], [1, 2, 3, 4])
    data = bytearray(clean.read_bytes())
    at = data.rindex(struct.pack("<qHH", 3, 3, 1))  # the third event's struct: move its x off the 10-px sensor
    struct.pack_into("<H", data, at + 8, 12)
    clean.write_bytes(bytes(data))
    with pytest.raises(EvsortError, match="outside"):
        _compiled(clean)
    assert summarize(clean) is None


@pytest.mark.parametrize("compression", ["none", "lz4"])
@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_files_are_declined_or_give_the_compiled_figures(tmp_path, compression, data):
    base = tmp_path / f"base_{compression}.aedat4"
    if not base.exists():
        _write(base, _recording(n=2000), compression=compression, packet_events=300)
    raw = bytearray(base.read_bytes())
    raw = raw[: data.draw(st.integers(14, len(raw)))]
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= 1 << data.draw(st.integers(0, 7))
    p = tmp_path / "damaged.aedat4"
    p.write_bytes(bytes(raw))
    got = _plain(p)
    try:
        want = _compiled(p)
    except EvsortError:
        assert got is None
    else:
        assert got is None or got == want
