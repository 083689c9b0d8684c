"""Preprocessing filter stages: hot pixels, spatio-temporal correlation, refractory, ROI, polarity, subsampling.

Each stage is a thin class over numba kernels in the private ``_*.py`` modules
(tonic's functional/transforms split); the kernels are usable on their own.
"""

from .geometry import BitShiftSubsample, PolaritySelect, RegionOfInterest
from .hot_pixels import HotPixelFilter, HotPixelMask
from .noise import (
    BackgroundActivityFilter,
    SpatioTemporalFilter,
    stc_decisions,
    stc_filter,
)
from .refractory import RefractoryFilter

__all__ = [
    "BackgroundActivityFilter",
    "BitShiftSubsample",
    "HotPixelFilter",
    "HotPixelMask",
    "PolaritySelect",
    "RefractoryFilter",
    "RegionOfInterest",
    "SpatioTemporalFilter",
    "stc_decisions",
    "stc_filter",
]
