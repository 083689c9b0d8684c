"""Generator parameters: fixed values or ranges drawn per recording or per object.

A parameter's value is either a number (used as is) or a pair ``(lo, hi)``: a
uniform draw in that range, once per recording or once per object depending on
the parameter. Integer parameters draw integers, both ends included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from evsort.inspection.errors import ConfigError


@dataclass(frozen=True)
class Spec:
    """One parameter: default, whether it is an integer, drawn per object, and its unit/meaning."""

    default: Any
    doc: str
    integer: bool = False
    per_object: bool = False
    minimum: float | None = 0.0
    maximum: float | None = None
    kind: str = "number"  # "number", "bool" or "labels"


def _check_number(name: str, v, spec: Spec) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(float(v)):
        raise ConfigError(f"parameter {name}: expected a number or a (lo, hi) pair, got {v!r}")
    v = float(v)
    if spec.integer and v != int(v):
        raise ConfigError(f"parameter {name}: expected an integer, got {v!r}")
    if spec.minimum is not None and v < spec.minimum:
        raise ConfigError(f"parameter {name}: {v:g} is below its minimum {spec.minimum:g}")
    if spec.maximum is not None and v > spec.maximum:
        raise ConfigError(f"parameter {name}: {v:g} is above its maximum {spec.maximum:g}")
    return v


def normalise(name: str, value, spec: Spec):
    """Check a user value against its spec; return a float, a ``[lo, hi]`` list, a bool or a label list."""
    if spec.kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(f"parameter {name}: expected true or false, got {value!r}")
        return bool(value)
    if spec.kind == "labels":
        if value is None:
            return None
        if isinstance(value, str):
            value = [value]
        return [str(v) for v in value]
    if isinstance(value, (list, tuple, np.ndarray)):
        if len(value) != 2:
            raise ConfigError(f"parameter {name}: a range is two numbers (lo, hi), got {list(value)!r}")
        lo, hi = (_check_number(name, v, spec) for v in value)
        if lo > hi:
            raise ConfigError(f"parameter {name}: range ({lo:g}, {hi:g}) has lo > hi")
        return [lo, hi]
    return _check_number(name, value, spec)


def draw(value, spec: Spec, rng: np.random.Generator) -> float:
    """Draw a value: the number itself, or uniform in a ``[lo, hi]`` range (integers inclusive)."""
    if isinstance(value, list):
        lo, hi = value
        if spec.integer:
            return float(rng.integers(int(lo), int(hi) + 1))
        return float(rng.uniform(lo, hi)) if hi > lo else float(lo)
    return float(value)


def resolve(specs: Mapping[str, Spec], given: Mapping[str, Any]) -> dict:
    """Merge ``given`` over the defaults, checking names and values."""
    unknown = sorted(set(given) - set(specs))
    if unknown:
        raise ConfigError(f"unknown parameter(s) {', '.join(unknown)}; known: {', '.join(sorted(specs))}")
    out = {}
    for name, spec in specs.items():
        out[name] = normalise(name, given[name] if name in given else spec.default, spec)
    return out


def parse_cli_value(text: str):
    """Parse ``VALUE`` of a ``KEY=VALUE`` option: a number, ``lo,hi``, true/false, or a word list."""
    t = text.strip()
    if t.lower() in ("true", "yes", "on"):
        return True
    if t.lower() in ("false", "no", "off"):
        return False
    parts = [p.strip() for p in t.split(",") if p.strip()]
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        return parts if len(parts) != 1 else parts[0]
    if len(nums) == 1:
        return nums[0]
    return nums
