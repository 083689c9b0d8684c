"""The stage protocol every pipeline stage — built-in or third-party — implements.

A stage is a small class with

* a registry ``name`` and a one-line ``summary``;
* a ``kind`` saying what it consumes and produces (see :class:`StageKind`);
* a ``Config``: a pydantic model whose fields carry type, range, unit and help.
  The same schema drives the TOML pipeline file, ``--set stage.field=value``
  overrides, the GUI's parameter form and ``evsort plugins list``;
* ``process(item)`` for its kind, ``reset()`` to clear state between streams,
  ``setup(context)`` called once with the stream's facts before the first item, and
  ``finish()`` called at the end of the stream (trackers emit their last objects);
* optionally ``warm_up_sample = True`` (object and classifier stages): the runner may
  pass one synthetic sample through ``process`` before the first packet, so that the
  first real objects' latency does not carry the stage's lazy start (see
  :attr:`Stage.warm_up_sample`).

Hot loops belong in plain numba functions beside the stage, testable on their own.
Third-party stages are found through the ``evsort.stages`` entry-point group.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, ClassVar, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .annotations import choices as annotation_choices
from .errors import ConfigError
from .objects import ObjectUpdates

__all__ = [
    "StageKind",
    "StageConfig",
    "StreamContext",
    "Stage",
    "FilterStage",
    "TrackerStage",
    "ObjectStage",
    "ClassifierStage",
    "SorterStage",
    "SinkStage",
    "Field",
    "format_validation_error",
    "describe_range",
]


class StageKind(str, Enum):
    """What a stage consumes → produces."""

    FILTER = "filter"  # Packet -> Packet
    TRACKER = "tracker"  # Packet -> list[ObjectSample]
    OBJECT = "object"  # ObjectSample -> ObjectSample | None (windows, representations)
    CLASSIFIER = "classifier"  # ObjectSample -> Decision
    SORTER = "sorter"  # Decision -> Decision (action, time, nozzle)
    SINK = "sink"  # Decision (or ObjectSample) -> side effect


class StageConfig(BaseModel):
    """Base of every stage's config schema.

    Declare fields with :func:`pydantic.Field`: ``description`` is the one-line
    help, ``ge``/``le``/``gt``/``lt`` the allowed range, and
    ``json_schema_extra={"unit": "us"}`` the unit shown in forms and docs.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


@dataclass
class StreamContext:
    """Facts about the stream a pipeline runs over, given to :meth:`Stage.setup`."""

    width: int
    height: int
    source: str | None = None
    packet_span_us: int | None = 500
    metadata: dict = field(default_factory=dict)
    #: The stream's clock (stream time, packet arrivals), ticked by the runner once per packet;
    #: sorters read it for the decision time and the latencies. None outside a runner.
    clock: Any = None
    #: Later states of objects already handed on (trackers publish, sorters subscribe).
    updates: ObjectUpdates = field(default_factory=ObjectUpdates, compare=False, repr=False)


def format_validation_error(stage: str, err: ValidationError, schema: type[BaseModel] | None = None) -> str:
    """One readable line per invalid field: ``stage.field: message, got value (allowed: range)``.

    Unknown fields name the close matches among the schema's fields; a missing
    field does not echo the whole input.
    """
    from .registry import did_you_mean  # late: the registry imports this module

    fields = getattr(schema, "model_fields", {}) if schema is not None else {}
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(config)"
        msg = e["msg"]
        kind = e["type"]
        if kind == "extra_forbidden":
            name = str(e["loc"][-1]) if e["loc"] else ""
            msg = "unknown parameter" + did_you_mean(name, fields)
            if fields:
                msg += f" (known: {', '.join(fields)})"
        hint = ""
        if kind != "extra_forbidden" and e["loc"] and e["loc"][0] in fields:
            hint = describe_range(fields[e["loc"][0]])
            hint = f" (allowed: {hint})" if hint else ""
        if not e["loc"]:  # a rule over several fields (a model validator): no single field, no single input
            lines.append(f"{stage}: {msg}")
            continue
        got = f", got {e['input']!r}" if "input" in e and kind not in ("extra_forbidden", "missing") else ""
        lines.append(f"{stage}.{loc}: {msg}{got}{hint}")
    return "; ".join(lines)


M = TypeVar("M", bound=BaseModel)


def validated(schema: type[M], label: str, data: dict) -> M:
    """``schema(**data)``, or a :class:`ConfigError` that names ``label`` and the field (the one validation
    message the pipeline file, ``--set``, the runner's arguments and the GUI's forms all give)."""
    try:
        return schema(**data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(label, e, schema)) from None


def describe_range(finfo) -> str:
    """The allowed values of a pydantic field as text, e.g. ``>= 1, <= 8`` or ``one of 'a', 'b'``."""
    parts = []
    for m in finfo.metadata:
        for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<"), ("multiple_of", "multiple of")):
            v = getattr(m, attr, None)
            if v is not None:
                parts.append(f"{sym} {v}")
        for attr, sym in (("min_length", "at least {} items"), ("max_length", "at most {} items")):
            v = getattr(m, attr, None)
            if v is not None:
                parts.append(sym.format(v))
    choices = annotation_choices(finfo.annotation)
    if choices:
        parts.append("one of " + ", ".join(repr(c) for c in choices))
    return ", ".join(parts)


class Stage:
    """Base of all stages. Subclass one of the kind-specific bases below."""

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    kind: ClassVar[StageKind]
    Config: ClassVar[type[StageConfig]] = StageConfig
    #: Opt-in to the runner's warm-up (:mod:`evsort.inspection.warm_up`; object and classifier stages only). True
    #: says that :meth:`process` keeps nothing from one sample to the next, so the runner may call it once before the
    #: first packet with a synthetic sample (``source == "(warm-up)"``, ``object_id`` 0) and throw the result away:
    #: the stage's lazy imports and kernel loads then count as start-up instead of as the first objects' latency. A
    #: stage that keeps state across samples (counts, running statistics, a file it writes) leaves it False (the
    #: default): it never sees the sample, and the runner loads its package's cached numba kernels instead.
    warm_up_sample: ClassVar[bool] = False

    def __init__(self, config: StageConfig | dict | None = None, **overrides: Any):
        self.config = self.make_config(config, **overrides)
        self.context: StreamContext | None = None

    @classmethod
    def make_config(cls, config: StageConfig | dict | None = None, **overrides: Any) -> StageConfig:
        """Validate ``config`` (+ ``overrides``) against :attr:`Config`; raise :class:`ConfigError` naming stage and
        field."""
        data = config.model_dump() if isinstance(config, StageConfig) else dict(config or {})
        data.update(overrides)
        return validated(cls.Config, cls.name or cls.__name__, data)

    def configure(self, **changes: Any) -> None:
        """Change parameters while running (the GUI does this); invalid values leave the config as it was."""
        new = self.make_config(self.config, **changes)
        self.config = new
        self.on_config_changed()

    def on_config_changed(self) -> None:
        """Hook for stages that derive state from their config."""

    def setup(self, context: StreamContext) -> None:
        """Called once before the first item of a stream."""
        self.context = context

    def reset(self) -> None:
        """Forget all state kept between items."""

    def finish(self) -> list:
        """End of stream: return what is still pending (trackers: objects still in view)."""
        return []

    def process(self, item):  # pragma: no cover - each kind defines it
        raise TypeError(f"{type(self).__name__} does not define process()")


class FilterStage(Stage):
    """Packet → Packet: drops or changes events, keeps the span."""

    kind = StageKind.FILTER

    def absorb_previous(self, previous: "FilterStage | None") -> bool:
        """Offer to do the work of the filter right in front of this one, in this one's pass.

        The runner asks every filter that follows another directly (``previous``;
        None when the work of the one in front is not on offer, which undoes an
        earlier yes). Return True to take it over: the runner then skips
        ``previous``'s :meth:`process`, so the events out of this stage must be
        those the two would give in turn. ``previous`` stays set up and keeps its
        configuration (read it from there). Default: no.
        """
        return False


class TrackerStage(Stage):
    """Packet → list of :class:`ObjectSample` finished during that packet."""

    kind = StageKind.TRACKER


class ObjectStage(Stage):
    """ObjectSample → ObjectSample (or None to drop it): windows and representations."""

    kind = StageKind.OBJECT


class ClassifierStage(Stage):
    """ObjectSample → Decision."""

    kind = StageKind.CLASSIFIER


class SorterStage(Stage):
    """Decision → Decision with action, actuation time and place."""

    kind = StageKind.SORTER

    def take_revisions(self) -> list:
        """Decisions revised since the last call (a refined firing time, say): new :class:`Decision` objects with
        ``revision`` > 0 for objects decided earlier. The runner asks after every packet and hands them to the
        stages after this one. Default: none."""
        return []


class SinkStage(Stage):
    """Decision → side effect (file, database, network, viewer)."""

    kind = StageKind.SINK
