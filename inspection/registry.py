"""The stage registry: every stage a pipeline can ``use``, by name.

Stages arrive through the ``evsort.stages`` entry-point group — the built-in ones
in ``plugins/`` exactly like third-party ones — declared in a distribution's
``pyproject.toml``::

    [project.entry-points."evsort.stages"]
    stc = "evsort.plugins.stc:SpatioTemporalFilter"

The registry reads the entry-point metadata once (cheap) and imports a stage's
module only when the stage is used or listed. A plugin that fails to import, or
whose object is not a :class:`~evsort.inspection.stages.Stage` named like its
entry point, does not break anything else: using it raises a
:class:`~evsort.inspection.errors.PluginError` naming its distribution, and
``evsort plugins list`` shows it as broken. Tests and the GUI may also
:meth:`StageRegistry.register` classes in-process.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.metadata as md
import re
from dataclasses import dataclass
from typing import Iterable

from .errors import ConfigError, PluginError
from .stages import Stage, StageConfig, StageKind

__all__ = [
    "ENTRY_POINT_GROUP",
    "UnknownStageError",
    "StageEntry",
    "StageRegistry",
    "registry",
    "close_matches",
    "get_stage",
    "register",
]

#: The entry-point group third-party distributions (and evsort itself) register stages in.
ENTRY_POINT_GROUP = "evsort.stages"

#: Origin given to classes registered in-process with :meth:`StageRegistry.register`.
IN_PROCESS = "(registered in-process)"

_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class UnknownStageError(PluginError, ConfigError):
    """No stage is registered under the name: a plugin problem and, in a pipeline file, a config mistake."""


def close_matches(word: str, candidates: Iterable[str], n: int = 3) -> list[str]:
    """Candidates that look like a misspelling of ``word``, best first."""
    by_lower = {c.lower(): c for c in candidates}
    w = word.lower()
    hits = difflib.get_close_matches(w, list(by_lower), n=n, cutoff=0.6)
    if not hits:
        return []
    # keep only the matches about as good as the best: 'dtus' suggests 'dt_us', not also 'radius'
    score = {h: difflib.SequenceMatcher(None, w, h).ratio() for h in hits}
    best = max(score.values())
    return [by_lower[h] for h in hits if score[h] >= best - 0.1]


def did_you_mean(word: str, candidates: Iterable[str]) -> str:
    """``"; did you mean 'a' or 'b'?"`` or ``""`` when nothing is close."""
    hits = close_matches(word, candidates)
    if not hits:
        return ""
    return "; did you mean " + " or ".join(repr(h) for h in hits) + "?"


@dataclass
class StageEntry:
    """One registered stage name: where it comes from and, once loaded, its class or why it is broken.

    Attributes
    ----------
    name : str
        The name a pipeline ``use``\\ s.
    target : str
        ``module:attribute`` of the entry point, or the class's qualified name.
    distribution : str
        ``"name version"`` of the distribution that declares it, or :data:`IN_PROCESS`.
    cls : type of Stage or None
        The loaded class (None until loaded or when broken).
    error : str or None
        Why the plugin cannot be used.
    """

    name: str
    target: str
    distribution: str
    cls: type[Stage] | None = None
    error: str | None = None
    _entry_point: md.EntryPoint | None = None

    @property
    def loaded(self) -> bool:
        return self.cls is not None or self.error is not None

    @property
    def broken(self) -> bool:
        return self.error is not None

    @property
    def origin(self) -> str:
        """Where the stage comes from: package and distribution."""
        module = self.target.split(":", 1)[0]
        return f"{module} ({self.distribution})"


def _check_stage_class(obj, name: str) -> str | None:
    """Why ``obj`` cannot serve as stage ``name``, or None when it can."""
    if not isinstance(obj, type) or not issubclass(obj, Stage):
        return f"{obj!r} is not a subclass of evsort.inspection.stages.Stage"
    if obj.name != name:
        return f"class {obj.__qualname__} is named {obj.name!r}, but its entry point is {name!r}"
    if not isinstance(getattr(obj, "kind", None), StageKind):
        return (
            f"class {obj.__qualname__} has no stage kind; derive it from FilterStage, TrackerStage, ... not from Stage"
        )
    cfg = getattr(obj, "Config", None)
    if not isinstance(cfg, type) or not issubclass(cfg, StageConfig):
        return f"class {obj.__qualname__}.Config is not a StageConfig subclass"
    return None


class StageRegistry:
    """Stage names → stage classes, fed by an entry-point group and by :meth:`register`.

    Parameters
    ----------
    group : str
        The entry-point group to read (default :data:`ENTRY_POINT_GROUP`).
    """

    def __init__(self, group: str = ENTRY_POINT_GROUP):
        self.group = group
        self._entries: dict[str, StageEntry] | None = None
        self._local: dict[str, StageEntry] = {}

    # discovery ------------------------------------------------------------------
    def refresh(self) -> None:
        """Forget what was discovered, so newly installed distributions are seen on next use.

        Stages registered in-process are kept.
        """
        importlib.invalidate_caches()
        self._entries = None

    def _scan(self) -> dict[str, StageEntry]:
        if self._entries is not None:
            return self._entries
        found: dict[str, StageEntry] = {}
        for ep in md.entry_points(group=self.group):
            dist = ep.dist
            dist_name = f"{dist.metadata['Name']} {dist.version}" if dist is not None else "unknown distribution"
            entry = StageEntry(ep.name, ep.value, dist_name, _entry_point=ep)
            if not _NAME_RE.match(ep.name):
                entry.error = f"entry point name {ep.name!r} is not a valid stage name (letters, digits, _)"
            old = found.get(ep.name)
            if old is not None:
                if old.target == ep.value:
                    continue  # the same distribution seen twice on sys.path
                old.error = old.error or (
                    f"stage name {ep.name!r} is declared twice: {old.target} by {old.distribution} "
                    f"and {ep.value} by {dist_name}; uninstall one of them"
                )
                continue
            found[ep.name] = entry
        self._entries = found
        return found

    def _all(self) -> dict[str, StageEntry]:
        merged = dict(self._scan())
        merged.update(self._local)  # in-process registrations shadow entry points (tests, GUI)
        return merged

    def _load(self, entry: StageEntry) -> StageEntry:
        if entry.loaded or entry._entry_point is None:
            return entry
        try:
            obj = entry._entry_point.load()
        except Exception as e:  # a broken third-party plugin must not take the product down
            entry.error = f"cannot import {entry.target}: {type(e).__name__}: {e}"
            return entry
        problem = _check_stage_class(obj, entry.name)
        if problem:
            entry.error = problem
        else:
            entry.cls = obj
        return entry

    # queries --------------------------------------------------------------------
    def names(self) -> list[str]:
        """Every registered stage name (broken ones included), sorted."""
        return sorted(self._all())

    def __contains__(self, name: str) -> bool:
        return name in self._all()

    def entry(self, name: str) -> StageEntry:
        """The loaded entry for ``name``; unknown names raise :class:`PluginError` with close matches."""
        entries = self._all()
        e = entries.get(name)
        if e is None:
            known = sorted(entries)
            hint = did_you_mean(name, known)
            if not hint:
                hint = f"; known stages: {', '.join(known)}" if known else "; no stages are installed"
            raise UnknownStageError(f"unknown stage {name!r}{hint}")
        return self._load(e)

    def get(self, name: str) -> type[Stage]:
        """The stage class registered as ``name``.

        Raises
        ------
        PluginError
            When the name is unknown (with close matches), or the plugin is broken
            (naming its distribution and what is wrong).
        """
        e = self.entry(name)
        if e.error is not None:
            raise PluginError(f"stage {name!r} from {e.distribution} is broken: {e.error}")
        return e.cls

    def create(self, name: str, params: dict | None = None) -> Stage:
        """Instantiate stage ``name`` with validated ``params``."""
        return self.get(name)(params)

    def has_local(self) -> bool:
        """True when stages were registered in this process (they shadow or add to the installed ones)."""
        return bool(self._local)

    def entries(self) -> list[StageEntry]:
        """All entries, loaded, sorted by name; broken ones carry their :attr:`StageEntry.error`."""
        return [self._load(e) for _, e in sorted(self._all().items())]

    # in-process registration --------------------------------------------------------
    def register(self, cls: type[Stage], *, replace: bool = False) -> type[Stage]:
        """Register a stage class in this process (usable as a decorator).

        Raises
        ------
        PluginError
            When ``cls`` is not a proper stage, or its name is taken and ``replace`` is false.
        """
        if not isinstance(cls, type) or not issubclass(cls, Stage):
            raise PluginError(f"{cls!r} is not a subclass of evsort.inspection.stages.Stage")
        name = getattr(cls, "name", "")
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise PluginError(f"{cls!r} needs a class attribute `name` made of letters, digits and _ ")
        problem = _check_stage_class(cls, name)
        if problem:
            raise PluginError(problem)
        if not replace and name in self._all():
            old = self._all()[name]
            if old.cls is not cls:
                raise PluginError(
                    f"stage name {name!r} is already registered by {old.origin}; pass replace=True to override it"
                )
        self._local[name] = StageEntry(name, f"{cls.__module__}:{cls.__qualname__}", IN_PROCESS, cls=cls)
        return cls

    def unregister(self, name: str) -> None:
        """Remove an in-process registration (entry points cannot be removed)."""
        self._local.pop(name, None)


#: The process-wide registry the CLI, the runner and the GUI use.
registry = StageRegistry()


def get_stage(name: str) -> type[Stage]:
    """Shortcut for ``registry.get(name)``."""
    return registry.get(name)


def register(cls: type[Stage]) -> type[Stage]:
    """Shortcut for ``registry.register(cls)`` (a class decorator)."""
    return registry.register(cls)
