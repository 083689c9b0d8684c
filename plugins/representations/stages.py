"""Representation stages (object → object): each fills ``sample.features[key]`` from the sample's window.

Thin classes over the functions of this package: the stage's config holds the
function's parameters, ``key`` names the feature (default: the stage's name).
A window stage before them sets the window; without one the whole sample is used.
"""

from __future__ import annotations

from typing import ClassVar, Literal

from evsort.inspection.objects import ObjectSample
from evsort.inspection.stages import Field, ObjectStage, StageConfig

from .frames import histogram, recency, spikes, time_surface, voxel_grid
from .hats import hats, hats_image
from .matrixlstm import matrixlstm_input
from .reconstruction import reconstruction

__all__ = [
    "MADE_BY_KEY",
    "HatsStage",
    "HistogramStage",
    "MatrixLstmInputStage",
    "ReconstructionStage",
    "RecencyStage",
    "RepresentationStage",
    "SpikesStage",
    "TimeSurfaceStage",
    "VoxelGridStage",
]


#: ``sample.features[MADE_BY_KEY][key]``: which stage computed ``features[key]``, with which parameters and on which
#: window — so a classifier can reuse the array when it matches its model's input spec.
MADE_BY_KEY = "made_by"


def _key_field():
    return Field(None, description="Name of the entry in sample.features (default: the stage's name).")


class RepresentationStage(ObjectStage):
    """Base: ``process`` stores :meth:`compute` of the sample under ``features[key or name]``."""

    params: ClassVar[tuple[str, ...]] = ()
    #: every representation is a pure function of the sample (subclasses that keep state must set False)
    warm_up_sample: ClassVar[bool] = True

    def compute(self, sample: ObjectSample):  # pragma: no cover - each subclass defines it
        raise NotImplementedError

    def kwargs(self) -> dict:
        return {k: getattr(self.config, k) for k in self.params}

    def made_with(self) -> dict:
        """The parameters that shape the array (:meth:`kwargs` and any output option), for ``MADE_BY_KEY``."""
        return self.kwargs()

    def process(self, sample: ObjectSample) -> ObjectSample:
        key = getattr(self.config, "key", None) or self.name
        sample.features[key] = self.compute(sample)
        sample.features.setdefault(MADE_BY_KEY, {})[key] = {
            "stage": self.name, "params": self.made_with(), "window_us": sample.window_us,
        }
        return sample


class HistogramConfig(StageConfig):
    key: str | None = _key_field()


class HistogramStage(RepresentationStage):
    """Two-channel event counts ``(2, H, W)`` float32 (0 OFF, 1 ON)."""

    name = "histogram"
    summary = "Event counts per pixel and polarity: (2, H, W) float32."
    Config = HistogramConfig

    def compute(self, sample):
        return histogram(sample)


class TimeSurfaceConfig(StageConfig):
    tau_us: float = Field(1000.0, gt=0, le=1e9, description="Decay time constant.", json_schema_extra={"unit": "us"})
    key: str | None = _key_field()


class TimeSurfaceStage(RepresentationStage):
    """Per-polarity exponential time surface at the window's end, ``(2, H, W)`` float32."""

    name = "time_surface"
    summary = "Per-polarity exponential time surface at the window's end: (2, H, W) float32."
    Config = TimeSurfaceConfig
    params = ("tau_us",)

    def compute(self, sample):
        return time_surface(sample, **self.kwargs())


class RecencyConfig(StageConfig):
    ts_us: float = Field(20_000.0, gt=0, le=1e9, description="Ts (seed 000: 20 ms fast near motion, 100 ms slow).",
                         json_schema_extra={"unit": "us"})
    i_max: int = Field(255, ge=1, le=255, description="Imax, brightness of a pixel that fired at the read-out time.")
    key: str | None = _key_field()


class RecencyStage(RepresentationStage):
    """Polarity-agnostic recency image ``Imax exp(-dt / Ts)`` (seed 000), ``(H, W)`` uint8."""

    name = "recency"
    summary = "Polarity-agnostic recency image Imax*exp(-dt/Ts) via a lookup table: (H, W) uint8."
    Config = RecencyConfig
    params = ("ts_us", "i_max")

    def compute(self, sample):
        return recency(sample, **self.kwargs())


class VoxelGridConfig(StageConfig):
    n_bins: int = Field(5, ge=1, le=1000, description="Time bins C.")
    convention: Literal["e2vid", "tonic"] = Field("e2vid", description="Time scaling: rpg_e2vid's C-1 or tonic's C.")
    key: str | None = _key_field()


class VoxelGridStage(RepresentationStage):
    """Voxel grid over the window, signed polarity bilinear in time, ``(C, H, W)`` float32."""

    name = "voxel_grid"
    summary = "Voxel grid: signed polarity split bilinearly over C time bins: (C, H, W) float32."
    Config = VoxelGridConfig
    params = ("n_bins", "convention")

    def compute(self, sample):
        return voxel_grid(sample, **self.kwargs())


class SpikesConfig(StageConfig):
    n_bins: int = Field(25, ge=1, le=100_000, description="Time bins over the window.")
    count: bool = Field(False, description="Count events per bin instead of a 0/1 spike.")
    key: str | None = _key_field()


class SpikesStage(RepresentationStage):
    """Spike tensor for spiking networks, ``(bins, 2, H, W)`` uint8."""

    name = "spikes"
    summary = "Spike tensor over the window: (time bins, 2, H, W) uint8 for the SNNs."
    Config = SpikesConfig
    params = ("n_bins", "count")

    def compute(self, sample):
        return spikes(sample, **self.kwargs())


class ReconstructionConfig(StageConfig):
    alpha_per_s: float = Field(400.0, gt=0, le=1e7, description="Cut-off α of the complementary filter (1/T keeps a "
                               "window's texture).", json_schema_extra={"unit": "1/s"})
    sigma: float = Field(32.0, gt=0, le=255, description="Contrast step per event, grey levels.")
    output: Literal["float", "uint8", "raw"] = Field("float", description="float: [0, 1] with mid-grey 0.5; uint8: "
                                                     "128+L clipped; raw: 128+L.")
    key: str | None = _key_field()


class ReconstructionStage(RepresentationStage):
    """Event-only complementary-filter reconstruction at the window's end, ``(H, W)``."""

    name = "reconstruction"
    summary = "Grey image from events alone (Scheerlinck's complementary filter), read at the window's end: (H, W)."
    Config = ReconstructionConfig
    params = ("alpha_per_s", "sigma", "output")

    def compute(self, sample):
        return reconstruction(sample, **self.kwargs())


class HatsConfig(StageConfig):
    cell_size: int = Field(3, ge=1, le=256, description="Cell side K (paper: 3).", json_schema_extra={"unit": "px"})
    rho: int = Field(1, ge=0, le=32, description="Surface radius ρ (paper: 1); 2ρ+1 <= K.",
                     json_schema_extra={"unit": "px"})
    tau_us: float = Field(1000.0, gt=0, le=1e9, description="Decay time constant τ.", json_schema_extra={"unit": "us"})
    memory_us: int | None = Field(None, ge=0, description="How far back a surface looks (default: the whole window).",
                                  json_schema_extra={"unit": "us"})
    decay: Literal["exp", "lin"] = Field("exp", description="Exponential or linear decay.")
    layout: Literal["cells", "image"] = Field("image", description="cells: (n_cells, 2, S, S); image: (2, H', W').")
    key: str | None = _key_field()


class HatsStage(RepresentationStage):
    """HATS histograms, as the ``(cells, 2, S, S)`` array or laid out as a ``(2, H', W')`` image (default)."""

    name = "hats"
    summary = "Histograms of averaged time surfaces (Sironi et al.) over K x K cells: image (2, H', W') or cells."
    Config = HatsConfig
    params = ("cell_size", "rho", "tau_us", "memory_us", "decay")

    def made_with(self):
        return {**self.kwargs(), "layout": self.config.layout}

    def compute(self, sample):
        h = hats(sample, **self.kwargs())
        if self.config.layout == "cells":
            return h
        ev = sample.events
        return hats_image(h, ev.width, ev.height, self.config.cell_size)


class MatrixLstmConfig(StageConfig):
    use_window: bool = Field(False, description="Use only the window (the paper feeds MatrixLSTM the whole stream).")
    key: str | None = _key_field()


class MatrixLstmInputStage(RepresentationStage):
    """Per-pixel event sequences (polarity, normalised time since the pixel's last event) packed by pixel."""

    name = "matrixlstm_input"
    summary = "Per-pixel event sequences packed for one LSTM over all pixels (MatrixLSTM input)."
    Config = MatrixLstmConfig

    def made_with(self):
        return {"use_window": self.config.use_window}

    def compute(self, sample):
        if self.config.use_window:
            return matrixlstm_input(sample)
        a, b = (sample.fully_visible_us or (None, None))
        ev = sample.events
        return matrixlstm_input(ev, t_start=a, t_end=b)
