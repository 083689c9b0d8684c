"""A pipeline: an ordered list of configured stages, each enabled or not, plus how to cut packets.

A pipeline is written as TOML (schema in ``docs/pipelines.md``)::

    [pipeline]
    name = "freefall"
    packet_us = 500            # or packet_events = N

    [[stage]]
    use = "stc"                # registry name
    id = "stc_coarse"          # optional; needed when a stage is used twice
    enabled = true             # optional, default true
    [stage.params]
    k = 2
    dt_us = 2000

Every parameter is checked against its stage's schema when the pipeline is
built, and again on every change (``--set stc.dt_us=2000``, the GUI's form), so
a running pipeline never holds an invalid value. Stages are addressed by their
``id``, which defaults to the ``use`` name.

Data flows by kind: filters (packets → packets), at most one tracker (packets →
object samples), object stages, at most one classifier (samples → decisions),
sorters (decisions → decisions). Sinks observe whatever flows at their place and
may stand anywhere.
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from types import NoneType
from typing import Any, Iterable, Iterator, get_origin

import tomli_w
from pydantic import Field, ValidationError

from .annotations import is_path, is_textual, union_args
from .errors import ConfigError, EvsortError, PluginError
from .registry import StageRegistry, did_you_mean
from .registry import registry as default_registry
from .stages import Stage, StageConfig, StageKind, format_validation_error, validated

__all__ = ["PipelineSettings", "Step", "Pipeline", "parse_override", "parse_value", "dump_toml"]

_ID_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")

#: Where each kind may stand: ranks never decrease along the pipeline (sinks stand anywhere).
_RANK = {StageKind.FILTER: 0, StageKind.TRACKER: 1, StageKind.OBJECT: 2, StageKind.CLASSIFIER: 3, StageKind.SORTER: 4}
#: Kinds the chain can hold at most once: a second one would have nothing to consume.
_SINGLE = (StageKind.TRACKER, StageKind.CLASSIFIER)

_TOP_KEYS = ("pipeline", "stage")
_STAGE_KEYS = ("use", "id", "enabled", "params")


#: Largest packets allowed: a packet is held in memory whole, and stages keep per-packet scratch space.
MAX_PACKET_US = 10_000_000
MAX_PACKET_EVENTS = 10_000_000


class PipelineSettings(StageConfig):
    """The ``[pipeline]`` table: name and packet cutting."""

    name: str = Field("pipeline", description="Name shown in the GUI and in reports.")
    description: str = Field("", description="One line saying what the pipeline is for.")
    packet_us: int | None = Field(
        500, ge=1, le=MAX_PACKET_US, description="Packet span (packets by time).", json_schema_extra={"unit": "us"}
    )
    packet_events: int | None = Field(
        None, ge=1, le=MAX_PACKET_EVENTS, description="Events per packet (packets by count; overrides packet_us).",
        json_schema_extra={"unit": "events"},
    )


@dataclass
class Step:
    """One stage in a pipeline.

    Attributes
    ----------
    use : str
        Registry name of the stage.
    stage : Stage
        The configured instance.
    enabled : bool
        Disabled steps are skipped when the pipeline runs.
    explicit_id : str or None
        The ``id`` given in the spec; the address is ``explicit_id or use``.
    """

    use: str
    stage: Stage
    enabled: bool = True
    explicit_id: str | None = None

    @property
    def id(self) -> str:
        return self.explicit_id or self.use

    @property
    def kind(self) -> StageKind:
        return self.stage.kind

    @property
    def config(self) -> StageConfig:
        return self.stage.config


# ------------------------------------------------------------------------------------
# value parsing (--set)


def _toml_value(raw: str):
    try:
        return True, tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return False, None


def parse_value(raw: str, annotation) -> Any:
    """Turn the text of ``--set field=TEXT`` into a value for a field of type ``annotation``.

    Text fields (str, paths, string choices) take the text as typed (TOML-quoted
    text is unquoted). Others read it as a TOML value (``2000``, ``1.5``,
    ``true``, ``[1, 2]``); ``1,2`` works for list fields; ``none`` for fields that
    allow None. Whatever does not parse goes to the schema as text, whose error
    then names the allowed range.
    """
    raw = raw.strip()
    args = union_args(annotation)
    if NoneType in args and raw.lower() in ("none", "null", ""):
        return None
    args = tuple(a for a in args if a is not NoneType)
    if raw[:1] in ('"', "'"):
        ok, v = _toml_value(raw)
        if ok and isinstance(v, str):
            return v
    if args and all(is_textual(a) for a in args):
        return raw
    ok, v = _toml_value(raw)
    if ok:
        return v
    if any(get_origin(a) in (list, tuple, set, frozenset) for a in args) and "," in raw:
        items = []
        for part in raw.split(","):
            ok, v = _toml_value(part.strip())
            items.append(v if ok else part.strip())
        return items
    return raw


def parse_override(text: str) -> tuple[str, str, str]:
    """Split ``STAGE.FIELD=VALUE`` into its three parts (the value stays text)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    stage, dot, fld = key.partition(".")
    if not sep or not dot or not stage or not fld:
        raise ConfigError(f"--set {text!r}: expected STAGE.FIELD=VALUE, e.g. stc.dt_us=2000")
    return stage, fld.strip(), raw


# ------------------------------------------------------------------------------------
# TOML output: [pipeline], then one [[stage]] with its [stage.params] per stage, values on one line


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.match(k) else _toml_literal(k)


def _toml_literal(v) -> str:
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_literal(x)}" for k, x in v.items()) + " }" if v else "{}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_literal(x) for x in v) + "]"
    return tomli_w.dumps({"v": v})[4:].rstrip("\n")


def _toml_table(d: dict) -> str:
    return "".join(f"{_toml_key(k)} = {_toml_literal(v)}\n" for k, v in d.items())


def dump_toml(spec: dict) -> str:
    """Write the dict form of a pipeline as TOML laid out like a hand-written file."""
    out = ["[pipeline]\n", _toml_table(spec.get("pipeline", {}))]
    for st in spec.get("stage", []):
        out.append("\n[[stage]]\n")
        out.append(_toml_table({k: v for k, v in st.items() if k != "params"}))
        if st.get("params"):
            out.append("[stage.params]\n")
            out.append(_toml_table(st["params"]))
    return "".join(out)


def _toml_params(step: Step, only_changed: bool) -> dict:
    cfg = step.stage.config
    data = cfg.model_dump(mode="json")
    fields = type(cfg).model_fields
    out = {}
    for k, v in data.items():
        default = fields[k].get_default(call_default_factory=True)
        if only_changed and getattr(cfg, k) == default:
            continue
        if v is None:
            if default is None:
                continue  # absent means the default, which is None
            raise ConfigError(f"{step.id}.{k}: None cannot be stored in TOML (its default is {default!r})")
        out[k] = v
    return out


def _path_fields(cls: type[Stage]) -> set[str]:
    """Fields holding file paths: typed as a path, or marked ``json_schema_extra={"path": True}``."""
    out = set()
    for k, f in cls.Config.model_fields.items():
        extra = f.json_schema_extra if isinstance(f.json_schema_extra, dict) else {}
        if extra.get("path") or is_path(f.annotation):
            out.add(k)
    return out


class Pipeline:
    """Ordered stages, each enabled or not, and the packet cutting they run with.

    Parameters
    ----------
    steps : iterable of Step
        The stages in order.
    settings : PipelineSettings, optional
        Name and packet cutting.
    registry : StageRegistry, optional
        Where stage names are looked up (default: the process-wide registry).
    base_dir : path, optional
        Directory that relative paths in stage parameters are relative to (the TOML file's).
    """

    def __init__(
        self,
        steps: Iterable[Step] = (),
        settings: PipelineSettings | None = None,
        *,
        registry: StageRegistry | None = None,
        base_dir: str | os.PathLike | None = None,
    ):
        self.settings = settings or PipelineSettings()
        self.registry = registry or default_registry
        self.base_dir = Path(base_dir) if base_dir is not None else None
        self.steps: list[Step] = list(steps)
        self._check_structure(self.steps)
        #: Bumped by every change of which stages run or in what order; a running
        #: :class:`~evsort.inspection.runner.Runner` picks the change up at the next packet.
        self.revision = 0

    # construction ------------------------------------------------------------------
    @classmethod
    def from_spec(
        cls,
        spec: dict,
        *,
        registry: StageRegistry | None = None,
        source: str | None = None,
        base_dir: str | os.PathLike | None = None,
    ) -> "Pipeline":
        """Build from the dict form of the TOML file (``{"pipeline": {...}, "stage": [...]}``).

        Raises
        ------
        ConfigError
            For unknown keys, stages or parameters (with close matches) and out-of-range values.
        PluginError
            For a broken plugin.
        """
        where = f"{source}: " if source else ""
        if not isinstance(spec, dict):
            raise ConfigError(f"{where}a pipeline is a table with [pipeline] and [[stage]] entries")
        for k in spec:
            if k not in _TOP_KEYS:
                raise ConfigError(
                    f"{where}unknown top-level key {k!r}{did_you_mean(k, _TOP_KEYS)} (known: [pipeline], [[stage]])"
                )
        head = spec.get("pipeline", {})
        if not isinstance(head, dict):
            raise ConfigError(f"{where}[pipeline] must be a table")
        try:
            settings = validated(PipelineSettings, "pipeline", head)
        except ConfigError as e:
            raise ConfigError(f"{where}{e}") from None
        if "packet_events" in head and "packet_us" in head:
            raise ConfigError(f"{where}[pipeline] gives both packet_us and packet_events; keep one")
        if "packet_events" in head:
            settings.packet_us = None
        stages = spec.get("stage", [])
        if not isinstance(stages, list):
            raise ConfigError(f"{where}stages are written as [[stage]] tables (an array), not [stage]")
        pipe = cls((), settings, registry=registry, base_dir=base_dir)
        for i, st in enumerate(stages, 1):
            if not isinstance(st, dict):
                raise ConfigError(f"{where}stage #{i}: must be a table")
            use = st.get("use")
            label = f"{where}stage #{i}" + (f" ({use!r})" if isinstance(use, str) else "")
            for k in st:
                if k not in _STAGE_KEYS:
                    extra = " — parameters go under [stage.params]" if k not in ("name", "type") else ""
                    raise ConfigError(
                        f"{label}: unknown key {k!r}{did_you_mean(k, _STAGE_KEYS)}{extra} (known: "
                        f"{', '.join(_STAGE_KEYS)})"
                    )
            if not isinstance(use, str) or not use:
                raise ConfigError(f"{label}: needs `use = \"STAGE_NAME\"`")
            enabled = st.get("enabled", True)
            if not isinstance(enabled, bool):
                raise ConfigError(f"{label}: enabled must be true or false, got {enabled!r}")
            params = st.get("params", {})
            if not isinstance(params, dict):
                raise ConfigError(f"{label}: params must be a table ([stage.params])")
            try:
                pipe.insert(len(pipe.steps), use, params, id=st.get("id"), enabled=enabled)
            except (ConfigError, PluginError) as e:
                raise type(e)(f"{label}: {e}") from e.__cause__
        return pipe

    @classmethod
    def from_toml(cls, text: str, *, source: str | None = None, registry: StageRegistry | None = None,
                  base_dir: str | os.PathLike | None = None) -> "Pipeline":
        """Build from TOML text; ``source`` names it in error messages."""
        try:
            spec = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{source or 'pipeline'}: not valid TOML: {e}") from None
        return cls.from_spec(spec, registry=registry, source=source, base_dir=base_dir)

    @classmethod
    def load(cls, config: str | os.PathLike, *, registry: StageRegistry | None = None) -> "Pipeline":
        """A preset by name (``"freefall"``) or a pipeline TOML file by path."""
        from .presets import resolve

        text, source, base_dir = resolve(config)
        pipe = cls.from_toml(text, source=source, registry=registry, base_dir=base_dir)
        return pipe

    # export ------------------------------------------------------------------------
    def to_spec(self, *, only_changed: bool = False) -> dict:
        """The dict form of the TOML file; ``only_changed`` leaves out parameters at their defaults."""
        head = self.settings.model_dump(exclude_none=True)
        if self.settings.packet_events is not None:
            head.pop("packet_us", None)
        if not head.get("description"):
            head.pop("description", None)
        stages = []
        for s in self.steps:
            d: dict = {"use": s.use}
            if s.explicit_id:
                d["id"] = s.explicit_id
            d["enabled"] = s.enabled
            params = _toml_params(s, only_changed)
            if params:
                d["params"] = params
            stages.append(d)
        return {"pipeline": head, "stage": stages}

    def to_toml(self, *, only_changed: bool = False) -> str:
        """The pipeline as TOML text that :meth:`from_toml` reads back to an equal pipeline."""
        return dump_toml(self.to_spec(only_changed=only_changed))

    def save(self, path: str | os.PathLike, *, only_changed: bool = False) -> None:
        """Write :meth:`to_toml` to ``path``; path parameters inside its folder are written relative to it."""
        path = Path(path)
        spec = self.to_spec(only_changed=only_changed)
        folder = path.parent.resolve()
        for s, d in zip(self.steps, spec["stage"]):
            for k in _path_fields(type(s.stage)) & set(d.get("params", {})):
                p = Path(d["params"][k])
                if p.is_absolute() and p.resolve().is_relative_to(folder):
                    d["params"][k] = p.resolve().relative_to(folder).as_posix()
        path.write_text(dump_toml(spec), encoding="utf-8")

    def clone(self) -> "Pipeline":
        """A new pipeline with the same stages and parameters and fresh stage instances (no state).

        For running one configuration on several streams at once (a process
        pool, a cluster: send :meth:`to_spec` and call :meth:`from_spec` there).
        """
        return Pipeline.from_spec(self.to_spec(), registry=self.registry, base_dir=self.base_dir)

    # access ------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.settings.name

    def __len__(self) -> int:
        return len(self.steps)

    def __iter__(self) -> Iterator[Step]:
        return iter(self.steps)

    def __getitem__(self, key: int | str) -> Step:
        return self.steps[key] if isinstance(key, int) else self.step(key)

    def __repr__(self) -> str:
        inner = ", ".join(s.id + ("" if s.enabled else " (off)") for s in self.steps)
        return f"Pipeline({self.name!r}: {inner})"

    def enabled_steps(self) -> list[Step]:
        return [s for s in self.steps if s.enabled]

    def index(self, address: str) -> int:
        """Position of the step addressed by its ``id``, or by its ``use`` name when that is unambiguous."""
        for i, s in enumerate(self.steps):
            if s.id == address:
                return i
        hits = [i for i, s in enumerate(self.steps) if s.use == address]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            ids = ", ".join(self.steps[i].id for i in hits)
            raise ConfigError(f"stage {address!r} appears {len(hits)} times; address one by its id ({ids})")
        ids = [s.id for s in self.steps]
        hint = did_you_mean(address, ids + [s.use for s in self.steps])
        raise ConfigError(f"no stage {address!r} in pipeline {self.name!r}{hint} (stages: {', '.join(ids) or 'none'})")

    def step(self, address: str) -> Step:
        return self.steps[self.index(address)]

    @property
    def packetization(self) -> dict:
        """Keyword arguments for :func:`~evsort.inspection.packets.packetize`."""
        if self.settings.packet_events is not None:
            return {"span_us": None, "count": self.settings.packet_events}
        return {"span_us": self.settings.packet_us or 500, "count": None}

    # changes -----------------------------------------------------------------------
    def _make_stage(self, cls: type[Stage], label: str, params: dict) -> Stage:
        params = dict(params)
        if self.base_dir is not None:
            for k in _path_fields(cls) & set(params):
                v = params[k]
                if isinstance(v, str) and v and not Path(v).is_absolute():
                    params[k] = str(self.base_dir / v)
        config = validated(cls.Config, label, params)
        try:
            return cls(config)
        except EvsortError:
            raise
        except Exception as e:
            raise PluginError(f"stage {label!r} ({cls.__module__}) failed to start: {type(e).__name__}: {e}") from e

    def insert(self, index: int, use: str | Stage, params: dict | None = None, *, id: str | None = None,
               enabled: bool = True) -> Step:
        """Insert a stage — a registry name with ``params``, or a ready instance — before position ``index``."""
        if isinstance(use, Stage):
            if params:
                raise ConfigError("give params when inserting by name, not with a ready stage instance")
            stage, name = use, use.name
        else:
            name = use
            cls = self.registry.get(use)
            stage = self._make_stage(cls, id or use, params or {})
        if id is not None and (not isinstance(id, str) or not _ID_RE.match(id)):
            raise ConfigError(f"stage id {id!r} must start with a letter and hold only letters, digits, _ and -")
        step = Step(name, stage, bool(enabled), id)
        new = list(self.steps)
        new.insert(index if index >= 0 else len(new) + index + 1, step)
        self._check_structure(new)
        self.steps = new
        self.revision += 1
        return step

    def position_for(self, use: str | Stage | StageKind) -> int:
        """Where a new stage of this kind belongs: the last position the order rule allows
        (filters, tracker, object stages, classifier, sorters; sinks anywhere, so at the end)."""
        if isinstance(use, StageKind):
            kind = use
        else:
            kind = use.kind if isinstance(use, Stage) else self.registry.get(use).kind
        if kind is StageKind.SINK:
            return len(self.steps)
        rank = _RANK[kind]
        ranks = [None if s.kind is StageKind.SINK else _RANK[s.kind] for s in self.steps]
        for i in range(len(ranks), -1, -1):
            if all(r is None or r <= rank for r in ranks[:i]) and all(r is None or r >= rank for r in ranks[i:]):
                return i
        return len(self.steps)  # no place (a second tracker, say): insert() then says why

    def append(
        self, use: str | Stage, params: dict | None = None, *, id: str | None = None, enabled: bool = True
    ) -> Step:
        return self.insert(len(self.steps), use, params, id=id, enabled=enabled)

    def remove(self, address: str) -> Step:
        new = list(self.steps)
        step = new.pop(self.index(address))
        self._check_structure(new)
        self.steps = new
        self.revision += 1
        return step

    def move(self, address: str, index: int) -> None:
        """Move a step to position ``index`` (counted after taking it out)."""
        new = list(self.steps)
        step = new.pop(self.index(address))
        if not 0 <= index <= len(new):
            raise ConfigError(f"cannot move {address!r} to position {index}: the pipeline has {len(self.steps)} stages")
        new.insert(index, step)
        self._check_structure(new)
        self.steps = new
        self.revision += 1

    def set_enabled(self, address: str, enabled: bool) -> None:
        """Switch a stage on or off (also while running: the runner follows at the next packet)."""
        step = self.step(address)
        if step.enabled != bool(enabled):
            step.enabled = bool(enabled)
            self.revision += 1

    def enable(self, address: str) -> None:
        self.set_enabled(address, True)

    def disable(self, address: str) -> None:
        self.set_enabled(address, False)

    def set(self, address: str, field: str, value: Any) -> None:
        """Set one parameter — ``set("stc", "dt_us", 2000)`` — or ``enabled``, or a ``pipeline`` setting.

        The value is validated by the stage's schema (also while running); an
        invalid one leaves the config as it was.
        """
        if address == "pipeline" and not any(s.id == "pipeline" for s in self.steps):
            self._set_setting(field, value)
            return
        step = self.step(address)
        fields = type(step.stage.config).model_fields
        if field == "enabled" and "enabled" not in fields:
            if isinstance(value, str):
                value = parse_value(value, bool)
            if not isinstance(value, bool):
                raise ConfigError(f"{step.id}.enabled: must be true or false, got {value!r}")
            self.set_enabled(step.id, value)
            return
        if field not in fields:
            hint = did_you_mean(field, list(fields) + ["enabled"])
            raise ConfigError(
                f"{step.id}.{field}: unknown parameter of stage {step.use!r}{hint} (known: {', '.join(fields)})"
            )
        try:
            config = step.stage.make_config(step.stage.config, **{field: value})
        except ConfigError as e:
            msg = str(e)
            if step.explicit_id and msg.startswith(step.use + "."):
                msg = step.id + msg[len(step.use):]
            raise ConfigError(msg) from None
        step.stage.config = config
        step.stage.on_config_changed()

    def _set_setting(self, field: str, value: Any) -> None:
        fields = PipelineSettings.model_fields
        if field not in fields:
            raise ConfigError(
                f"pipeline.{field}: unknown setting{did_you_mean(field, fields)} (known: {', '.join(fields)})"
            )
        if isinstance(value, str):
            value = parse_value(value, fields[field].annotation)
        try:
            setattr(self.settings, field, value)
        except ValidationError as e:
            raise ConfigError(format_validation_error("pipeline", e, PipelineSettings)) from None
        if field == "packet_events" and value is not None:
            self.settings.packet_us = None
        elif field == "packet_us" and value is not None:
            self.settings.packet_events = None

    def override(self, text: str) -> None:
        """Apply one ``STAGE.FIELD=VALUE`` override, the value parsed by the field's type."""
        address, field, raw = parse_override(text)
        if address == "pipeline" and not any(s.id == "pipeline" for s in self.steps):
            self._set_setting(field, raw)
            return
        step = self.step(address)
        fields = type(step.stage.config).model_fields
        ann = fields[field].annotation if field in fields else bool if field == "enabled" else str
        self.set(address, field, parse_value(raw, ann))

    def apply_overrides(self, overrides: Iterable[str]) -> None:
        for text in overrides:
            self.override(text)

    def reset(self) -> None:
        """Reset every stage's state (the GUI does this on seek or restart)."""
        for s in self.steps:
            s.stage.reset()

    # checks ------------------------------------------------------------------------
    @staticmethod
    def _check_structure(steps: list[Step]) -> None:
        seen: dict[str, int] = {}
        for i, s in enumerate(steps, 1):
            if s.id in seen:
                raise ConfigError(
                    f"stage #{i} ({s.use!r}): the id {s.id!r} is already used by stage #{seen[s.id]}; "
                    f"give one of them another `id`"
                )
            seen[s.id] = i
        rank, where = -1, None
        for i, s in enumerate(steps, 1):
            k = s.kind
            if k is StageKind.SINK:
                continue
            r = _RANK[k]
            if r < rank:
                raise ConfigError(
                    f"stage #{i} ({s.id!r}, a {k.value}) cannot come after stage #{where[0]} ({where[1]!r}, a "
                    f"{where[2]}): "
                    "the order is filters, tracker, object stages, classifier, sorters"
                )
            rank, where = r, (i, s.id, k.value)
        for k in _SINGLE:
            hits = [s.id for s in steps if s.kind is k]
            if len(hits) > 1:
                raise ConfigError(f"a pipeline holds at most one {k.value}; this one has {', '.join(hits)}")

    def validate(self) -> None:
        """Check that the enabled stages make a chain that can run.

        Object stages and classifiers need a tracker before them, sorters a classifier.
        """
        self._check_structure(self.steps)
        kinds = {s.kind for s in self.enabled_steps()}
        for s in self.enabled_steps():
            if s.kind in (StageKind.OBJECT, StageKind.CLASSIFIER) and StageKind.TRACKER not in kinds:
                raise ConfigError(f"stage {s.id!r} ({s.kind.value}) needs an enabled tracker before it")
            if s.kind is StageKind.SORTER and StageKind.CLASSIFIER not in kinds:
                raise ConfigError(f"stage {s.id!r} (sorter) needs an enabled classifier before it")
