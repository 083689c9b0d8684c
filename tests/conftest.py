"""Shared fixtures: where the real sample recordings are, Qt offscreen, temp outputs."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace
from typing import Literal

import numpy as np
import pytest
from hypothesis import settings

from evsort.inspection.events import Events
from evsort.inspection.objects import Decision, ObjectSample
from evsort.inspection.registry import StageRegistry
from evsort.inspection.registry import registry as global_registry
from evsort.inspection.stages import (
    ClassifierStage,
    Field,
    FilterStage,
    ObjectStage,
    SinkStage,
    SorterStage,
    StageConfig,
    TrackerStage,
)

# CI must be repeatable: property and fuzz tests draw the same examples every run there.
# Locally they explore new ones (and keep failures in .hypothesis/).
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL = SHARED / "data" / "real"


def real_file(rel: str) -> Path:
    """Path of a file under ../shared/data/real; skips the test when it is absent."""
    p = REAL / rel
    if not p.exists():
        pytest.skip(f"real sample {rel} not available (../shared absent)")
    return p


@pytest.fixture
def free_port():
    """A function that gives a loopback TCP port nobody listens on (for a test's server or a refused connect)."""
    import socket

    def pick() -> int:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    return pick


@pytest.fixture
def real():
    """Call with a path relative to ../shared/data/real."""
    return real_file


# Toy stages with known behaviour for the registry, pipeline, runner and CLI tests ----------
class MinX(FilterStage):
    """Keeps events with x >= min_x."""

    name = "toy_min_x"
    summary = "Keep events right of a column."

    class Config(StageConfig):
        min_x: int = Field(0, ge=0, le=4096, description="First column kept.", json_schema_extra={"unit": "px"})

    def __init__(self, config=None, **kw):
        super().__init__(config, **kw)
        self.setups = []
        self.finished = 0
        self.resets = 0

    def setup(self, context):
        super().setup(context)
        self.setups.append(context)

    def reset(self):
        self.resets += 1

    def finish(self):
        self.finished += 1
        return []

    def process(self, packet):
        ev = packet.events
        return packet.with_events(ev[ev.x >= self.config.min_x])


class Boom(FilterStage):
    """Raises on the first packet that holds an event at or after ``at_us``."""

    name = "toy_boom"
    summary = "Fails on purpose."

    class Config(StageConfig):
        at_us: int = Field(
            0, ge=0, description="Time of the first event that makes it fail.", json_schema_extra={"unit": "us"}
        )
        returns_none: bool = Field(False, description="Return None instead of raising.")

    def process(self, packet):
        if len(packet) and packet.events.t[-1] >= self.config.at_us:
            if self.config.returns_none:
                return None
            raise ValueError("kaboom")
        return packet


class Delay(FilterStage):
    """Holds back the last packet and returns it from finish() (tests leftover flow)."""

    name = "toy_delay"
    summary = "Delays packets by one."

    def setup(self, context):
        super().setup(context)
        self.held = None

    def process(self, packet):
        out, self.held = (self.held if self.held is not None else packet.with_events(packet.events[:0])), packet
        return out

    def finish(self):
        return [self.held] if self.held is not None else []


class PacketTracker(TrackerStage):
    """One object per packet holding >= min_events events; the last packet's object comes out of finish()."""

    name = "toy_tracker"
    summary = "One object per busy packet."

    class Config(StageConfig):
        min_events: int = Field(1, ge=1, description="Events a packet needs to make an object.")

    def setup(self, context):
        super().setup(context)
        self.next_id = 0
        self.pending = None

    def reset(self):
        self.next_id = 0
        self.pending = None

    def _sample(self, packet):
        self.next_id += 1
        ev = packet.events
        return ObjectSample(self.next_id, 8, ev, packet.t_start, packet.t_end, np.zeros((1, 5)))

    def process(self, packet):
        out = []
        if self.pending is not None:
            out.append(self.pending)
            self.pending = None
        if len(packet) >= self.config.min_events:
            self.pending = self._sample(packet)
        return out

    def finish(self):
        return [self.pending] if self.pending is not None else []


class DropSmall(ObjectStage):
    """Drops samples with fewer than ``min_events`` events."""

    name = "toy_drop_small"
    summary = "Drop small objects."

    class Config(StageConfig):
        min_events: int = Field(0, ge=0, description="Fewest events kept.")
        fail_on: int = Field(-1, description="Object id that makes it raise (-1: never).")

    def process(self, sample):
        if sample.object_id == self.config.fail_on:
            raise RuntimeError("bad object")
        if sample.n_events < self.config.min_events:
            return None
        sample.features["seen"] = True
        return sample


class Parity(ClassifierStage):
    """Labels an object by the parity of its event count."""

    name = "toy_parity"
    summary = "Even or odd."

    def process(self, sample):
        label = "even" if sample.n_events % 2 == 0 else "odd"
        return Decision(sample.object_id, label, 1.0)


class EjectEven(SorterStage):
    """Ejects even objects."""

    name = "toy_eject_even"
    summary = "Eject the even ones."

    def process(self, decision):
        decision.action = "eject" if decision.label == "even" else "pass"
        return decision


class Collect(SinkStage):
    """Keeps what it sees."""

    name = "toy_collect"
    summary = "Collects items."

    def setup(self, context):
        super().setup(context)
        self.items = []
        self.finished = 0

    def process(self, item):
        self.items.append(item)

    def finish(self):
        self.finished += 1
        return []


class Typed(FilterStage):
    """A stage with one field of every common type (for --set parsing)."""

    name = "toy_typed"
    summary = "Every field type."

    class Config(StageConfig):
        count: int = Field(3, ge=1, le=10, description="An integer.", json_schema_extra={"unit": "events"})
        ratio: float = Field(0.5, gt=0, lt=1, description="A fraction.")
        flag: bool = Field(False, description="A switch.")
        label: str = Field("a", description="Some text.")
        path: Path | None = Field(None, description="A file.")
        mask: str | None = Field(None, description="A file named by text.", json_schema_extra={"path": True})
        mode: Literal["fast", "exact"] = Field("fast", description="A choice.")
        sizes: list[int] = Field(default_factory=lambda: [1, 2], description="A list.")
        limit: int | None = Field(None, ge=0, description="Optional limit.")

    def process(self, packet):
        return packet


class PassThrough(FilterStage):
    """Returns the packet unchanged (runner overhead)."""

    name = "toy_pass"
    summary = "Does nothing."

    def process(self, packet):
        return packet


TOYS = SimpleNamespace(
    MinX=MinX, Boom=Boom, Delay=Delay, PacketTracker=PacketTracker, DropSmall=DropSmall, Parity=Parity,
    EjectEven=EjectEven, Collect=Collect, Typed=Typed, PassThrough=PassThrough,
)
ALL = [MinX, Boom, Delay, PacketTracker, DropSmall, Parity, EjectEven, Collect, Typed, PassThrough]


@pytest.fixture
def toys():
    """The toy stage classes."""
    return TOYS


@pytest.fixture
def toy_registry():
    """A registry holding the toys (besides whatever entry points are installed)."""
    reg = StageRegistry()
    for cls in ALL:
        reg.register(cls)
    return reg


@pytest.fixture
def global_toys():
    """The toys registered in the process-wide registry (the CLI's), removed afterwards."""
    for cls in ALL:
        global_registry.register(cls, replace=True)
    yield TOYS
    for cls in ALL:
        global_registry.unregister(cls.name)


def make_events(t, x=None, y=None, p=None, w=16, h=8) -> Events:
    t = np.asarray(t, np.int64)
    n = len(t)
    x = np.arange(n) % w if x is None else x
    y = np.zeros(n) if y is None else y
    p = np.ones(n) if p is None else p
    return Events(t, x, y, p, w, h)


@pytest.fixture
def events():
    """Build Events from columns: events(t, x=None, y=None, p=None, w=16, h=8)."""
    return make_events
