"""Spatio-temporal correlation (background-activity) filter stages.

:class:`SpatioTemporalFilter` (``stc``) keeps an event when at least ``k``
distinct neighbouring pixels within ``radius`` fired within the last ``dt_us``
µs; :class:`BackgroundActivityFilter` is the same filter with ``k = 1`` by
default (the classic jAER/DV filter). The exact rule — own pixel excluded,
inclusive window, state updated by every event — is documented in
:mod:`evsort.plugins.filters._stc`.

Paper settings (seed paper): ``k = 2``, ``dt_us = 2000`` for balls, ``500`` for beans.

The STC stage can also drop hot pixels in the same pass (``hot_pixel_mask``);
that gives the same events as a ``hot_pixels`` stage followed by ``stc``, faster.
"""

from __future__ import annotations

import numpy as np
from pydantic import model_validator

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events
from evsort.inspection.packets import Packet
from evsort.inspection.stages import Field, FilterStage, StageConfig, StreamContext

from . import _stc
from ._compact import OutputColumns
from .hot_pixels import HotPixelFilter, HotPixelMask, _load_mask

_P_OUT, _P_DT = _stc.P_OUT, _stc.P_DT

__all__ = ["StcState", "stc_decisions", "stc_filter", "SpatioTemporalFilter", "BackgroundActivityFilter"]


class StcState:
    """Timestamp maps of one sensor, kept between packets.

    Parameters
    ----------
    width, height : int
        Sensor size.
    radius : int
        Neighbourhood radius (pixels).
    k : int
        Distinct supporting neighbours required.
    same_polarity : bool
        One map per polarity.
    hot : HotPixelMask or bool image, optional
        Pixels whose events are dropped before the test.

    Notes
    -----
    The layout of :attr:`ts` and :attr:`prm` is described in :mod:`evsort.plugins.filters._stc`.
    """

    def __init__(self, width: int, height: int, *, radius: int = 1, k: int = 2, same_polarity: bool = False, hot=None):
        self.width, self.height = int(width), int(height)
        self.radius, self.k, self.same_polarity = int(radius), int(k), bool(same_polarity)
        if (self.radius, self.same_polarity) not in _stc.KERNELS:
            raise ConfigError(f"stc: radius must be 1, 2 or 3, got {radius}")
        if not 1 <= self.k <= (2 * self.radius + 1) ** 2 - 1:
            raise ConfigError(
                f"stc: k = {k} must be between 1 and the {(2 * self.radius + 1) ** 2 - 1} neighbours of radius {radius}"
            )
        self.stride = self.width + 2 * self.radius
        self.plane = self.stride * (self.height + 2 * self.radius)
        planes = 2 if self.same_polarity else 1
        cells = planes * self.plane
        self.ts = np.full(cells + _stc.TAIL, _stc.NEVER, dtype=np.int32)
        self._hot_at = np.empty(0, np.int64)  # map cells (first plane) of the hot pixels
        if hot is not None:
            self.set_hot(hot)
        self.prm = np.zeros(_stc.N_PARAMS, np.int64)
        self.prm[_stc.P_STRIDE] = self.stride
        self.prm[_stc.P_PLANE] = self.plane
        self.prm[_stc.P_MAP] = cells
        self.prm[_stc.P_RADIUS] = self.radius
        self.prm[_stc.P_K] = self.k
        self.prm[_stc.P_SAME_POLARITY] = self.same_polarity
        self._dt_us = None
        self._filter, self._decide = _stc.KERNELS[self.radius, self.same_polarity]

    def set_hot(self, hot) -> None:
        """Drop the events of these pixels from now on (HotPixelMask, bool image or None: none).

        Pixels that stop being hot get clean cells — as if their events had been
        dropped before this filter all along, which is what a hot-pixel stage in
        front of it does; the other cells keep their times.
        """
        if hot is None:
            img = np.zeros((self.height, self.width), bool)
        else:
            img = hot.as_image() if isinstance(hot, HotPixelMask) else np.asarray(hot, dtype=bool)
        if img.shape != (self.height, self.width):
            raise ConfigError(f"hot-pixel mask of shape {img.shape} does not fit a {self.width}x{self.height} sensor")
        ys, xs = np.nonzero(img)
        at = (ys + self.radius) * self.stride + xs + self.radius
        planes = 2 if self.same_polarity else 1
        for pl in range(planes):
            self.ts[self._hot_at + pl * self.plane] = _stc.NEVER
            self.ts[at + pl * self.plane] = _stc.HOT
        self._hot_at = at.astype(np.int64)

    @property
    def base(self) -> int | None:
        """Time origin of the maps (µs); None before the first event."""
        return int(self.prm[_stc.P_BASE]) if self.prm[_stc.P_HAS_BASE] else None

    def _check(self, events: Events) -> None:
        if events.width != self.width or events.height != self.height:
            raise ConfigError(
                f"stc: state is for a {self.width}x{self.height} sensor, the packet is {events.width}x{events.height}"
            )

    @staticmethod
    def _too_long() -> ConfigError:
        return ConfigError(f"stc: one packet spans more than {_stc.REBASE_AT} us; cut the stream into smaller packets")

    def filter(self, events: Events, dt_us: int, out: OutputColumns | None = None) -> Events:
        """The supported events (written to ``out``, fresh columns if not given); updates the maps."""
        if events.t.shape[0] == 0:
            return events
        self._check(events)
        return self._run(events, dt_us, out if out is not None else OutputColumns(0))

    def _run(self, events: Events, dt_us: int, out: OutputColumns) -> Events:
        # the per-packet path (events non-empty and of this sensor), kept short: at
        # 2 400 events a packet, each microsecond of Python here is 0.4 ns per event
        prm = self.prm
        at = out.reserve(events.t.shape[0])
        prm[_P_OUT] = at
        if dt_us != self._dt_us:
            prm[_P_DT] = self._dt_us = dt_us
        m = self._filter(events.t, events.x, events.y, events.p, self.ts, prm, out.buf)
        if m < 0:
            raise self._too_long()
        return out.events(at, m, self.width, self.height)

    def decide(self, events: Events, dt_us: int, keep: np.ndarray) -> np.ndarray:
        """Write one uint8 decision per event into ``keep`` and update the maps."""
        if len(events) == 0:
            return keep
        self._check(events)
        self.prm[_stc.P_DT] = self._dt_us = dt_us
        ev = events
        if self._decide(ev.t, ev.x, ev.y, ev.p, self.ts, self.prm, keep) < 0:
            raise self._too_long()
        return keep


def stc_decisions(events: Events, *, dt_us: int = 2000, k: int = 2, radius: int = 1, same_polarity: bool = False,
                  hot=None, state: StcState | None = None) -> np.ndarray:
    """Boolean keep/drop decision per event (fresh state unless ``state`` is given)."""
    if state is None:
        state = StcState(events.width, events.height, radius=radius, k=k, same_polarity=same_polarity, hot=hot)
    keep = np.empty(len(events), np.uint8)
    state.decide(events, dt_us, keep)
    return keep.view(bool)


def stc_filter(events: Events, *, dt_us: int = 2000, k: int = 2, radius: int = 1, same_polarity: bool = False,
               hot=None, state: StcState | None = None) -> Events:
    """The supported events of ``events`` (fresh state unless ``state`` is given)."""
    if state is None:
        state = StcState(events.width, events.height, radius=radius, k=k, same_polarity=same_polarity, hot=hot)
    return state.filter(events, dt_us)


# --- stages --------------------------------------------------------------------------------


class StcConfig(StageConfig):
    dt_us: int = Field(2000, ge=1, le=10_000_000, description="Support window: a supporter at most this old counts.",
                       json_schema_extra={"unit": "us"})
    k: int = Field(
        2, ge=1, le=48, description="Distinct neighbouring pixels that must support an event (1 = classic BA filter)."
    )
    radius: int = Field(1, ge=1, le=3, description="Neighbourhood radius (1 = 8-neighbourhood).",
                        json_schema_extra={"unit": "px"})
    same_polarity: bool = Field(False, description="Count only supporters of the event's own polarity.")
    hot_pixel_mask: str | None = Field(
        None,
        description="Optional hot-pixel mask JSON: drop those pixels in the same pass (= hot_pixels stage first).",
        json_schema_extra={"path": True},
    )

    @model_validator(mode="after")
    def _k_fits(self):
        n = (2 * self.radius + 1) ** 2 - 1
        if self.k > n:
            raise ValueError(f"k = {self.k} exceeds the {n} neighbours of radius {self.radius}")
        return self


class SpatioTemporalFilter(FilterStage):
    """Keeps events supported by at least ``k`` recently active neighbouring pixels.

    State (timestamp maps) persists across packets; :meth:`reset` clears it.
    Changing ``k``, ``radius``, ``same_polarity`` or the mask while running starts
    from clean maps; changing ``dt_us`` keeps them.
    """

    name = "stc"
    summary = "Spatio-temporal correlation filter: keep events with >= k active neighbours within dt (paper: k=2)."
    Config = StcConfig

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self._state: StcState | None = None
        self._hot: HotPixelMask | None = None
        self._shape_key = None
        self._out = OutputColumns()
        self._hot_stage = None  # a hot-pixel stage whose work this one does (see absorb_previous)
        self._hot_seen = None  # that stage's mask as last applied to the maps

    def absorb_previous(self, previous) -> bool:
        """Take over a ``hot_pixels`` stage right in front: drop its pixels in this pass.

        One pass instead of two and the same events (1.6x faster on the bench's
        conveyor stream). That stage's mask is read at every packet, so masks
        learned or edited while running take effect at once. One difference
        remains, for at most ``dt_us`` after such an edit: a pixel that has just
        become hot stops supporting its neighbours at once, where behind a
        separate stage its last event would still count until it is ``dt_us`` old.
        """
        stage = previous if isinstance(previous, HotPixelFilter) else None
        if stage is not self._hot_stage:
            self._hot_stage = stage
            self._hot_seen = None
            if stage is None and self._state is not None:
                self._state.set_hot(self._hot)
        return stage is not None

    def _key(self, width, height):
        c = self.config
        return (width, height, c.radius, c.k == 1, c.k, c.same_polarity, c.hot_pixel_mask)

    def _build(self, width: int, height: int) -> None:
        c = self.config
        self._hot = _load_mask(c.hot_pixel_mask, width, height, self.name) if c.hot_pixel_mask else None
        self._state = StcState(width, height, radius=c.radius, k=c.k, same_polarity=c.same_polarity, hot=self._hot)
        self._shape_key = self._key(width, height)
        self._hot_seen = None

    def setup(self, context: StreamContext) -> None:
        super().setup(context)
        self._build(context.width, context.height)

    def reset(self) -> None:
        self._state = None

    def on_config_changed(self) -> None:
        if self._state is not None and self._shape_key != self._key(self._state.width, self._state.height):
            self._state = None

    @property
    def hot_pixel_mask(self) -> HotPixelMask | None:
        return self._hot

    def process(self, packet: Packet) -> Packet:
        ev = packet.events
        st = self._state
        if st is None or st.width != ev.width or st.height != ev.height:
            self._build(ev.width, ev.height)
            st = self._state
        if self._hot_stage is not None:
            mask = self._hot_stage.mask_for(ev.width, ev.height)
            if mask is not self._hot_seen:
                st.set_hot(mask if self._hot is None else mask.merge(self._hot))
                self._hot_seen = mask
        if ev.t.shape[0] == 0:
            return packet
        return packet.with_events(st._run(ev, self.config.dt_us, self._out))


class BaConfig(StcConfig):
    k: int = Field(
        1, ge=1, le=48, description="Distinct neighbouring pixels that must support an event (1 = classic BA filter)."
    )


class BackgroundActivityFilter(SpatioTemporalFilter):
    """The classic background-activity filter: :class:`SpatioTemporalFilter` with ``k = 1``."""

    name = "background_activity"
    summary = "Classic background-activity filter (jAER/DV): keep events with an active neighbour within dt."
    Config = BaConfig
