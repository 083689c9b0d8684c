"""Event representations of object samples (ALGORITHMS.md §7): plain functions over ROI events, and object stages.

Functions (each takes :class:`~evsort.inspection.events.Events` or an
:class:`~evsort.inspection.objects.ObjectSample`, and returns a new array):

====================  ==============================================  =========
function              shape                                           dtype
====================  ==============================================  =========
``histogram``         (2, H, W)                                       float32
``time_surface``      (2, H, W)                                       float32
``recency``           (H, W)                                          uint8
``voxel_grid``        (C, H, W)                                       float32
``spikes``            (bins, 2, H, W)                                 uint8
``reconstruction``    (H, W)                                          float32 in [0, 1] (or uint8)
``hats``              (cells, 2, 2ρ+1, 2ρ+1)                          float32
``matrixlstm_input``  :class:`PixelSequences` (pixels, offsets, (E, 2) features)
====================  ==============================================  =========

Polarity channels: 0 = OFF, 1 = ON.
"""

from .frames import histogram, recency, recency_lut, spikes, time_surface, voxel_grid
from .hats import hats, hats_grid, hats_image
from .matrixlstm import PixelSequences, matrixlstm_input
from .reconstruction import ReconstructionState, reconstruction

__all__ = [
    "PixelSequences",
    "ReconstructionState",
    "hats",
    "hats_grid",
    "hats_image",
    "histogram",
    "matrixlstm_input",
    "recency",
    "recency_lut",
    "reconstruction",
    "spikes",
    "time_surface",
    "voxel_grid",
]
