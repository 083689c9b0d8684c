import numpy as np
import pytest

from evsort.inspection.events import Events, Frames, Imu, RecordingChunk, Triggers
from evsort.inspection.recording_stats import RecordingStats


def _events(t, w=10, h=10, seed=0):
    t = np.asarray(t, np.int64)
    rng = np.random.default_rng(seed)
    return Events(
        t, rng.integers(0, w, t.size), rng.integers(0, h, t.size), np.where(rng.random(t.size) < 0.4, 1, -1), w, h
    )


def _peak(t, w):
    b = t // w
    return int(np.bincount(b - b[0]).max())


@pytest.mark.parametrize("cuts", [[], [1], [137, 500, 501], list(range(10, 4000, 333))])
def test_chunking_does_not_change_the_figures(cuts):
    rng = np.random.default_rng(2)
    t = np.sort(rng.integers(-5_000, 95_000, 4000))  # negative times too: bins use floor division
    ev = _events(t)
    edges = [0, *cuts, len(ev)]
    s = RecordingStats((1000, 10_000, 333))
    for a, b in zip(edges[:-1], edges[1:]):
        s.add(ev[a:b])
    r = s.summary()
    assert r.events == 4000 and r.chunks == len(edges) - 1
    assert r.on_events == int(np.count_nonzero(ev.p > 0)) and r.off_events == 4000 - r.on_events
    assert (r.t_start_us, r.t_end_us, r.duration_us) == (int(t[0]), int(t[-1]), int(t[-1] - t[0]))
    for w in (333, 1000, 10_000):
        assert r.peak_events_per_bin[w] == _peak(t, w)
    assert r.peak_rate_hz(1000) == pytest.approx(_peak(t, 1000) * 1000.0)
    assert r.peak_rate_hz() == pytest.approx(_peak(t, 333) / 333e-6)
    assert r.mean_rate_hz == pytest.approx(4000 / (t[-1] - t[0]) * 1e6)


def test_gaps_and_side_streams():
    s = RecordingStats()
    s.add(
        RecordingChunk(
            _events([0, 1, 2]),
            frames=Frames([0, 5], np.zeros((2, 10, 10), np.uint8)),
            imu=Imu([1], np.zeros(3), np.zeros(3)),
        )
    )
    s.add(RecordingChunk(Events.empty(10, 10), triggers=Triggers([7, 8], [1, 0])))
    s.add(_events([5_000_000, 5_000_000, 5_000_000, 5_000_000]))
    r = s.summary()
    assert r.streams() == {"events": 7, "frames": 2, "imu": 1, "triggers": 2}
    assert r.peak_events_per_bin == {1000: 4, 10_000: 4}


def test_empty_and_single_event():
    r = RecordingStats().summary()
    assert r.events == 0 and r.on_fraction is None and r.mean_rate_hz is None and r.peak_rate_hz() is None
    s = RecordingStats()
    s.add(_events([42]))
    r = s.summary()
    assert r.duration_us == 0 and r.mean_rate_hz is None and r.peak_events_per_bin[1000] == 1


def test_bins_must_be_positive():
    with pytest.raises(ValueError):
        RecordingStats((0,))
    with pytest.raises(KeyError):
        RecordingStats((1000,)).summary().peak_rate_hz(10)
