"""The stage registry: entry points, in-process registration, broken plugins, close matches."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from evsort.inspection.errors import ConfigError, PluginError
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.registry import StageRegistry, UnknownStageError, close_matches
from evsort.inspection.runner import Runner
from evsort.inspection.stages import FilterStage, Stage, StageConfig

REPO = Path(__file__).resolve().parents[2]

PLUGIN_CODE = '''
"""A third-party stage, written against the public protocol only."""
from evsort.inspection.stages import Field, FilterStage, StageConfig


class Invert(FilterStage):
    name = "toy_invert"
    summary = "Flip every event's polarity."

    class Config(StageConfig):
        only_on: bool = Field(False, description="Flip ON events only.")

    def process(self, packet):
        ev = packet.events.copy()
        if self.config.only_on:
            ev.p[ev.p > 0] = -1
        else:
            ev.p[:] = -ev.p
        return packet.with_events(ev)


class NotAStage:
    name = "toy_not_a_stage"


class Misnamed(FilterStage):
    name = "something_else"

    def process(self, packet):
        return packet
'''


def _write_dist(
    root: Path,
    name: str,
    version: str,
    entries: dict[str, str],
    code: str | None = None,
    module: str = "evsort_toyplugin",
):
    """A project folder with a pyproject.toml declaring ``entries`` in evsort.stages."""
    proj = root / name
    (proj / "src" / module).mkdir(parents=True)
    (proj / "src" / module / "__init__.py").write_text(code if code is not None else PLUGIN_CODE)
    eps = "\n".join(f'{k} = "{v}"' for k, v in entries.items())
    (proj / "pyproject.toml").write_text(textwrap.dedent(f"""\
        [build-system]
        requires = ["hatchling"]
        build-backend = "hatchling.build"

        [project]
        name = "{name}"
        version = "{version}"

        [project.entry-points."evsort.stages"]
        """) + eps + textwrap.dedent(f"""

        [tool.hatch.build.targets.wheel]
        packages = ["src/{module}"]
        """))
    return proj


def _pip_install(project: Path, target: Path) -> None:
    """Build and install ``project`` into ``target`` with pip (offline, no isolation: hatchling is in the venv)."""
    pytest.importorskip("hatchling")
    cmd = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--no-build-isolation",
           "--disable-pip-version-check", "--target", str(target), str(project)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr


@pytest.fixture
def installed_plugin(tmp_path, monkeypatch):
    """The throwaway plugin distribution built and pip-installed into a folder on sys.path."""
    target = tmp_path / "site"
    proj = _write_dist(tmp_path, "evsort-toyplugin", "0.3", {
        "toy_invert": "evsort_toyplugin:Invert",
        "toy_not_a_stage": "evsort_toyplugin:NotAStage",
        "toy_misnamed": "evsort_toyplugin:Misnamed",
        "toy_missing_module": "evsort_toyplugin_gone:Thing",
    })
    _pip_install(proj, target)
    monkeypatch.syspath_prepend(str(target))
    yield target
    for mod in [m for m in sys.modules if m.startswith("evsort_toyplugin")]:
        del sys.modules[mod]


def test_installed_plugin_is_found_through_its_entry_point_and_runs(installed_plugin, events):
    reg = StageRegistry()
    assert "toy_invert" in reg.names()
    entry = reg.entry("toy_invert")
    assert entry.distribution == "evsort-toyplugin 0.3"
    assert entry.origin == "evsort_toyplugin (evsort-toyplugin 0.3)"
    cls = reg.get("toy_invert")
    assert issubclass(cls, FilterStage) and cls.__module__ == "evsort_toyplugin"

    pipe = Pipeline.from_spec({"stage": [{"use": "toy_invert"}]}, registry=reg)
    ev = events([0, 10, 20], p=[1, -1, 1])
    out = [r.packet.events for r in Runner(pipe).run(ev)]
    assert np.concatenate([e.p for e in out]).tolist() == [-1, 1, -1]


def test_broken_plugins_are_listed_and_fail_only_when_used(installed_plugin):
    reg = StageRegistry()
    entries = {e.name: e for e in reg.entries()}  # listing does not raise
    assert not entries["toy_invert"].broken
    assert "not a subclass" in entries["toy_not_a_stage"].error
    assert "named 'something_else'" in entries["toy_misnamed"].error
    assert "cannot import evsort_toyplugin_gone:Thing" in entries["toy_missing_module"].error
    with pytest.raises(
        PluginError, match=r"stage 'toy_missing_module' from evsort-toyplugin 0.3 is broken: cannot import"
    ):
        reg.get("toy_missing_module")
    with pytest.raises(PluginError, match="evsort-toyplugin 0.3"):
        Pipeline.from_spec({"stage": [{"use": "toy_not_a_stage"}]}, registry=reg)


def test_plugins_list_cli_shows_the_installed_plugin(installed_plugin):
    env = dict(os.environ, PYTHONPATH=str(installed_plugin))
    res = subprocess.run([sys.executable, "-m", "evsort.app", "plugins", "list", "--json"],
                         capture_output=True, text=True, env=env, timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr
    rows = {r["name"]: r for r in json.loads(res.stdout)}
    inv = rows["toy_invert"]
    assert inv["kind"] == "filter" and inv["distribution"] == "evsort-toyplugin 0.3" and not inv["broken"]
    assert inv["fields"][0]["name"] == "only_on" and inv["fields"][0]["type"] == "bool"
    assert rows["toy_missing_module"]["broken"] and "cannot import" in rows["toy_missing_module"]["error"]
    res = subprocess.run([sys.executable, "-m", "evsort.app", "plugins", "list"],
                         capture_output=True, text=True, env=env, timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr
    assert "toy_not_a_stage  broken  (evsort-toyplugin 0.3)" in res.stdout and "3 broken" in res.stdout


def test_refresh_sees_a_distribution_installed_after_first_use(tmp_path, monkeypatch):
    reg = StageRegistry()
    assert "toy_late" not in reg.names()
    site = tmp_path / "site"
    code = PLUGIN_CODE.replace('"toy_invert"', '"toy_late"')
    _pip_install(
        _write_dist(tmp_path, "evsort-late", "1.0", {"toy_late": "evsort_late:Invert"}, code, "evsort_late"), site
    )
    monkeypatch.syspath_prepend(str(site))
    assert "toy_late" not in reg.names()  # discovery is cached ...
    reg.refresh()
    assert reg.get("toy_late").name == "toy_late"  # ... until refreshed
    sys.modules.pop("evsort_late", None)


def test_same_name_from_two_distributions_is_reported(tmp_path, monkeypatch):
    site = tmp_path / "site"
    for dist in ("evsort-one", "evsort-two"):
        mod = dist.replace("-", "_")
        _pip_install(_write_dist(tmp_path, dist, "1.0", {"toy_invert": f"{mod}:Invert"}, module=mod), site)
    monkeypatch.syspath_prepend(str(site))
    entry = StageRegistry().entry("toy_invert")
    assert entry.broken and "declared twice" in entry.error
    assert "evsort-one 1.0" in entry.error and "evsort-two 1.0" in entry.error


def test_unknown_name_suggests_close_matches(toy_registry):
    with pytest.raises(UnknownStageError, match=r"unknown stage 'toy_min'; did you mean 'toy_min_x'"):
        toy_registry.get("toy_min")
    # both a plugin problem and, inside a pipeline file, a configuration mistake
    assert issubclass(UnknownStageError, PluginError) and issubclass(UnknownStageError, ConfigError)
    with pytest.raises(PluginError, match="known stages: .*toy_collect"):
        toy_registry.get("zzzzzzzz")


def test_close_matches_ignore_case():
    assert close_matches("STC", ["stc", "roi", "polarity"]) == ["stc"]
    assert close_matches("hot_pixel", ["hot_pixels", "roi"]) == ["hot_pixels"]
    assert close_matches("xyz", ["stc"]) == []
    assert close_matches("dtus", ["dt_us", "radius", "k"]) == ["dt_us"]  # only the matches about as good as the best


def test_register_checks_the_class(toy_registry, toys):
    class NoKind(Stage):
        name = "toy_no_kind"

    class BadConfig(FilterStage):
        name = "toy_bad_config"
        Config = dict

    class Unnamed(FilterStage):
        pass

    for cls, msg in (
        (NoKind, "no stage kind"),
        (BadConfig, "not a StageConfig"),
        (Unnamed, "needs a class attribute `name`"),
    ):
        with pytest.raises(PluginError, match=msg):
            toy_registry.register(cls)
    with pytest.raises(PluginError, match="not a subclass"):
        toy_registry.register(int)


def test_register_refuses_to_shadow_silently(toy_registry, toys):
    class Other(FilterStage):
        name = "toy_min_x"

        def process(self, packet):
            return packet

    with pytest.raises(PluginError, match="already registered"):
        toy_registry.register(Other)
    toy_registry.register(toys.MinX)  # registering the same class again is harmless
    toy_registry.register(Other, replace=True)
    assert toy_registry.get("toy_min_x") is Other
    toy_registry.unregister("toy_min_x")
    assert "toy_min_x" not in toy_registry


def test_register_works_as_a_decorator():
    reg = StageRegistry()

    @reg.register
    class Local(FilterStage):
        name = "toy_local"

        class Config(StageConfig):
            pass

        def process(self, packet):
            return packet

    assert reg.get("toy_local") is Local
    assert reg.entry("toy_local").distribution == "(registered in-process)"
    assert isinstance(reg.create("toy_local"), Local)


def test_builtin_stages_load_from_evsort_itself():
    """Every stage evsort declares in pyproject.toml loads, from the evsort distribution, with a summary and help on
    each field."""
    reg = StageRegistry()
    builtin = [e for e in reg.entries() if e.distribution.startswith("evsort ")]
    for e in builtin:
        assert not e.broken, e.error
        assert e.cls.summary, f"{e.name} has no summary"
        for fname, f in e.cls.Config.model_fields.items():
            assert f.description, f"{e.name}.{fname} has no help text"
