"""Which pipeline preset a recording opens with: the one that matches it, not always the same one.

Tried in order (the first that answers wins):

1. the preset remembered for this file (the user chose it when this file was open);
2. the scene named by the simulator's ground truth (``NAME.truth.json`` beside the
   recording, key ``scene``) or by the file's own metadata (``scene``), when a
   preset of that name exists;
3. the preset last used with a recording of the same sensor size;
4. the preset used last;
5. ``freefall``.

Qt-free: the GUI keeps the remembered choices and passes them in.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from . import presets

__all__ = ["PresetChoice", "choose_preset", "scene_of", "sensor_key", "DEFAULT_PRESET"]

DEFAULT_PRESET = "freefall"


@dataclass(frozen=True)
class PresetChoice:
    """A chosen preset (name or TOML path) and why, in words for the status bar."""

    preset: str
    reason: str


def sensor_key(width: int, height: int) -> str:
    return f"{int(width)}x{int(height)}"


def _truth_path(path: Path) -> Path:
    return path.with_name(path.name[: -len(path.suffix)] + ".truth.json" if path.suffix else path.name + ".truth.json")


def scene_of(path, metadata: dict | None = None) -> str | None:
    """The scene the recording shows, from its ground truth file or its metadata (None: not said)."""
    scene = (metadata or {}).get("scene")
    if isinstance(scene, str) and scene:
        return scene
    truth = _truth_path(Path(path))
    if truth.is_file():
        try:
            with open(truth, encoding="utf-8") as f:
                scene = json.load(f).get("scene")
        except (OSError, ValueError, AttributeError):
            return None  # an unreadable truth file says nothing about the preset
        if isinstance(scene, str) and scene:
            return scene
    return None


def _usable(preset: str | None) -> bool:
    if not preset:
        return False
    return preset in presets.names() or Path(preset).is_file()


def choose_preset(path, width: int, height: int, metadata: dict | None = None, *,
                  remembered: dict[str, str] | None = None, by_sensor: dict[str, str] | None = None,
                  last: str | None = None) -> PresetChoice:
    """The preset to open ``path`` with (see the module's order).

    Parameters
    ----------
    path : str or Path
        The recording.
    width, height : int
        Its sensor size.
    metadata : dict, optional
        The reader's ``info.metadata``.
    remembered : dict, optional
        Absolute file path -> preset chosen for it.
    by_sensor : dict, optional
        :func:`sensor_key` -> preset last used with that sensor size.
    last : str, optional
        The preset used last.
    """
    key = str(Path(path).resolve())
    chosen = (remembered or {}).get(key)
    if _usable(chosen):
        return PresetChoice(chosen, "remembered for this file")
    scene = scene_of(path, metadata)
    if scene is not None and scene in presets.names():
        return PresetChoice(scene, f"the recording's scene ({scene})")
    sensor = sensor_key(width, height)
    chosen = (by_sensor or {}).get(sensor)
    if _usable(chosen):
        return PresetChoice(chosen, f"last used with a {sensor} sensor")
    if _usable(last):
        return PresetChoice(last, "the last one used")
    return PresetChoice(DEFAULT_PRESET, "the default")
