"""Pipelines shipped with evsort, usable by name: ``--config freefall``, ``--config conveyor``.

Each preset is a TOML file in this package (schema in ``docs/pipelines.md``) with
the seed paper's parameters. :func:`resolve` also accepts a path to any pipeline
file.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from ..errors import ConfigError

__all__ = ["names", "text", "resolve"]


def _folder():
    return resources.files(__name__)


def names() -> list[str]:
    """Names of the shipped presets, sorted."""
    return sorted(p.name[: -len(".toml")] for p in _folder().iterdir() if p.name.endswith(".toml"))


def text(name: str) -> str:
    """TOML text of preset ``name``; unknown names raise :class:`ConfigError` with close matches."""
    f = _folder() / f"{name}.toml"
    if not f.is_file():
        from ..registry import did_you_mean

        known = names()
        raise ConfigError(
            f"unknown preset {name!r}{did_you_mean(name, known)} (presets: {', '.join(known)}; or give the path of a "
            ".toml file)"
        )
    return f.read_text(encoding="utf-8")


def _looks_like_path(s: str) -> bool:
    return s.endswith(".toml") or os.sep in s or "/" in s or (os.altsep is not None and os.altsep in s)


def resolve(config: str | os.PathLike) -> tuple[str, str, Path | None]:
    """``(toml_text, source_label, base_dir)`` for a preset name or a pipeline file path.

    An existing file wins over a preset of the same name; the base directory
    (for relative paths inside the file) is the file's folder, None for presets.
    """
    s = os.fspath(config)
    p = Path(s).expanduser()
    if p.is_file():
        try:
            return p.read_text(encoding="utf-8"), str(p), p.resolve().parent
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"{p}: cannot read pipeline file: {e}") from None
    if p.is_dir():
        raise ConfigError(f"{p}: is a directory; give a pipeline .toml file or a preset name ({', '.join(names())})")
    if _looks_like_path(s):
        raise ConfigError(f"{p}: no such pipeline file")
    return text(s), f"preset {s}", None
