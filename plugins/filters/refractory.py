"""Refractory-period filter stage: at most one event per pixel per period."""

from __future__ import annotations

from typing import Literal

import numpy as np

from evsort.inspection.packets import Packet
from evsort.inspection.stages import Field, FilterStage, StageConfig, StreamContext

from ._compact import OutputColumns
from ._refractory import NEVER, filter_refractory

__all__ = ["RefractoryFilter"]


class RefractoryConfig(StageConfig):
    period_us: int = Field(1000, ge=1, le=10_000_000, description="Dead time of a pixel after an event.",
                           json_schema_extra={"unit": "us"})
    restart_on: Literal["kept", "any"] = Field(
        "kept", description="Which events restart the period: 'kept' (rate limit) or 'any' (silence bursts)."
    )


class RefractoryFilter(FilterStage):
    """Drops an event when its pixel produced a (kept) event less than ``period_us`` before.

    Polarity does not matter: ON and OFF events share the pixel's period. An
    event exactly ``period_us`` after the reference event passes. State persists
    across packets; :meth:`reset` clears it.
    """

    name = "refractory"
    summary = "Per-pixel refractory period: drop events closer than period_us to the pixel's previous event."
    Config = RefractoryConfig

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self._last: np.ndarray | None = None
        self._size = None
        self._out = OutputColumns()

    def setup(self, context: StreamContext) -> None:
        super().setup(context)
        self._alloc(context.width, context.height)

    def _alloc(self, width: int, height: int) -> None:
        self._last = np.full(width * height, NEVER, dtype=np.int64)
        self._size = (width, height)

    def reset(self) -> None:
        self._last = None

    def process(self, packet: Packet) -> Packet:
        ev = packet.events
        if self._last is None or self._size != ev.sensor_size:
            self._alloc(ev.width, ev.height)
        if len(ev) == 0:
            return packet
        out = self._out
        at = out.reserve(len(ev))
        m = filter_refractory(ev.t, ev.x, ev.y, ev.p, self._last, ev.width, int(self.config.period_us),
                              self.config.restart_on == "any", out.buf, at)
        return packet.with_events(out.events(at, m, ev.width, ev.height))
