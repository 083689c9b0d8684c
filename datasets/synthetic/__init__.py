"""Synthetic event-camera recordings of the two inspection scenes, with ground truth.

``simulate(scene, objects, seed, ...)`` plans a recording from its seed (labels,
motions, appearance, sensor draw — the complete ground truth in ``rec.truth``)
and renders it lazily, in time order, through a DVS pixel model
(:mod:`.pixel_model`) when ``rec.chunks()`` is iterated. ``SCENES`` maps the
scene names ``"freefall"`` (painted wooden balls) and ``"conveyor"`` (white vs
Borlotti beans) to their classes, which carry ``labels``, ``roi_size`` and the
parameter specs.
"""

from .scenes import SCENES, ConveyorScene, FreeFallScene, Scene, ScenePlan, get_scene
from .simulator import (
    SimulatedRecording,
    load_truth,
    simulate,
    truth_path_for,
    write_truth,
)

__all__ = [
    "SCENES",
    "ConveyorScene",
    "FreeFallScene",
    "Scene",
    "ScenePlan",
    "SimulatedRecording",
    "get_scene",
    "load_truth",
    "simulate",
    "truth_path_for",
    "write_truth",
]
