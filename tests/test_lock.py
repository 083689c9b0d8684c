"""The lock (packaging/constraints.txt) pins every dependency, inside pyproject.toml's ranges."""

from __future__ import annotations

import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

REPO = Path(__file__).resolve().parents[1]


def _pins(name: str = "constraints.txt") -> dict[str, Version]:
    pins = {}
    for line in (REPO / "packaging" / name).read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not an exact pin (name==version)"
            pins[canonicalize_name(name)] = Version(version)
    return pins


def _requirements() -> list[tuple[str, Requirement]]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    out = [("dependencies", Requirement(r)) for r in project["dependencies"]]
    for extra, reqs in project["optional-dependencies"].items():
        out += [(f"[{extra}]", Requirement(r)) for r in reqs]
    return out


def test_every_dependency_is_pinned_inside_its_range():
    pins = _pins()
    problems = []
    for where, req in _requirements():
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue
        name = canonicalize_name(req.name)
        if name not in pins:
            problems.append(f"{where} {req}: not in the lock")
        elif not req.specifier.contains(pins[name], prereleases=True):
            problems.append(f"{where} {req}: the lock pins {pins[name]}")
        for extra in req.extras:  # dask[distributed] -> distributed
            if extra == "distributed" and "distributed" not in pins:
                problems.append(f"{where} {req}: distributed not in the lock")
    assert problems == []


def test_torch_is_pinned_to_the_cpu_build_on_disk():
    """2.13.0 is the CPU build these machines hold; a newer torch pulls a multi-GB CUDA build."""
    assert _pins()["torch"] == Version("2.13.0")


def test_the_oldest_set_lies_inside_the_ranges_at_their_lower_ends():
    """packaging/constraints-oldest.txt (setup.sh --oldest): each pin admitted, and no range admits an older one."""
    oldest = _pins("constraints-oldest.txt")
    problems = []
    for where, req in _requirements():
        name = canonicalize_name(req.name)
        if name not in oldest or name == "torch":
            continue
        if not req.specifier.contains(oldest[name], prereleases=True):
            problems.append(f"{where} {req}: the oldest set pins {oldest[name]}")
        lows = [Version(s.version) for s in req.specifier if s.operator == ">="]
        if lows and oldest[name].release[: len(lows[0].release)] != lows[0].release:
            problems.append(f"{where} {req}: the oldest set pins {oldest[name]}, not the lower bound")
    assert problems == []
