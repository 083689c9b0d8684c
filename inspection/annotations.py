"""What a config field's type annotation says: its alternatives, choices, whether it is text, its name.

One place for the introspection that schema validation messages, ``--set`` parsing, the
generated docs and the GUI's forms all need.
"""

from __future__ import annotations

from enum import Enum
from pathlib import PurePath
from types import NoneType, UnionType
from typing import Literal, Union, get_args, get_origin

__all__ = ["union_args", "choices", "is_bool", "is_textual", "is_path", "type_name"]


def union_args(ann) -> tuple:
    """The alternatives of ``X | Y`` (``Optional[X]`` included), else ``(ann,)``."""
    return get_args(ann) if get_origin(ann) in (Union, UnionType) else (ann,)


def choices(ann) -> list:
    """Allowed values of a Literal or Enum annotation (also inside ``X | None``), else ``[]``."""
    out: list = []
    for a in union_args(ann):
        if get_origin(a) is Literal:
            out += list(get_args(a))
        elif isinstance(a, type) and issubclass(a, Enum):
            out += [m.value for m in a]
    return out


def is_bool(ann) -> bool:
    """``bool`` or ``bool | None``."""
    return [a for a in union_args(ann) if a is not NoneType] == [bool]


def is_path(ann) -> bool:
    """A path type, or one alternative of the union is."""
    return any(isinstance(a, type) and issubclass(a, PurePath) for a in union_args(ann))


def is_textual(ann) -> bool:
    """Whether a field takes its value as text as typed (str, paths, string choices)."""
    if ann is str or (isinstance(ann, type) and issubclass(ann, PurePath)):
        return True
    if get_origin(ann) is Literal:
        return all(isinstance(a, str) for a in get_args(ann))
    if isinstance(ann, type) and issubclass(ann, Enum):
        return all(isinstance(m.value, str) for m in ann)
    return False


def type_name(ann) -> str:
    """A short, user-facing name of a field's type: ``int``, ``float | None``, ``'fast' | 'exact'``, ``list[int]``."""
    origin = get_origin(ann)
    if origin in (Union, UnionType):
        args = get_args(ann)
        parts = [type_name(a) for a in args if a is not NoneType]
        return " | ".join(parts) + (" | None" if NoneType in args else "")
    if origin is Literal:
        return " | ".join(repr(a) for a in get_args(ann))
    if origin in (list, tuple, set, frozenset, dict):
        args = [a for a in get_args(ann) if a is not Ellipsis]
        inner = ", ".join(type_name(a) for a in args)
        return f"{origin.__name__}[{inner}]" if inner else origin.__name__
    if isinstance(ann, type):
        if issubclass(ann, PurePath):
            return "path"
        if issubclass(ann, Enum):
            return " | ".join(repr(m.value) for m in ann)
        return ann.__name__
    return str(ann).replace("typing.", "")
