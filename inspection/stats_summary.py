"""What ``evsort info`` reports of a recording's events, once they are counted (no numba here).

:class:`~evsort.inspection.recording_stats.RecordingStats` fills a :class:`StatsSummary`
chunk by chunk with a compiled pass; :mod:`.aedat4_summary` fills one with numpy in a
process that does not import numba.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: Bin lengths (µs) over which the peak event rate is measured by default.
DEFAULT_BINS_US: tuple[int, ...] = (1_000, 10_000)


@dataclass
class StatsSummary:
    """The finished statistics of one recording.

    Attributes
    ----------
    events : int
        Number of events.
    on_events, off_events : int
        Events of polarity +1 and -1.
    t_start_us, t_end_us : int or None
        Timestamps of the first and the last event (None without events).
    frames, imu, triggers : int
        Number of APS frames, IMU samples and trigger events.
    peak_events_per_bin : dict of int to int
        For each bin length in µs, the most events seen in one bin.
    chunks : int
        Number of chunks the reader yielded.
    """

    events: int = 0
    on_events: int = 0
    off_events: int = 0
    t_start_us: int | None = None
    t_end_us: int | None = None
    frames: int = 0
    imu: int = 0
    triggers: int = 0
    peak_events_per_bin: dict[int, int] = field(default_factory=dict)
    chunks: int = 0

    @property
    def duration_us(self) -> int:
        """Time from the first to the last event, µs (0 for fewer than two events)."""
        if self.t_start_us is None or self.t_end_us is None:
            return 0
        return self.t_end_us - self.t_start_us

    @property
    def on_fraction(self) -> float | None:
        """Share of ON events, None without events."""
        return self.on_events / self.events if self.events else None

    @property
    def mean_rate_hz(self) -> float | None:
        """Events per second over the recording's duration; None when it lasts no time."""
        d = self.duration_us
        return self.events / d * 1e6 if d > 0 else None

    def peak_rate_hz(self, bin_us: int | None = None) -> float | None:
        """Highest rate (events/s) seen in one bin of ``bin_us`` µs (default: the shortest bin)."""
        if not self.peak_events_per_bin:
            return None
        if bin_us is None:
            bin_us = min(self.peak_events_per_bin)
        peak = self.peak_events_per_bin.get(int(bin_us))
        if peak is None:
            raise KeyError(
                f"no peak rate was measured over {bin_us} us bins; measured: {sorted(self.peak_events_per_bin)}"
            )
        return peak * 1_000_000 / bin_us if self.events else None

    def streams(self) -> dict[str, int]:
        """Items per stream: events, frames, imu, triggers."""
        return {"events": self.events, "frames": self.frames, "imu": self.imu, "triggers": self.triggers}
