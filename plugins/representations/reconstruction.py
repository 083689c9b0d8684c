"""Event-only intensity reconstruction: Scheerlinck et al.'s complementary filter without frames (paper §3.4.1)."""

from __future__ import annotations

import numpy as np

from evsort.inspection.errors import ConfigError

from ._common import as_events, positive, reference_time
from ._kernels import NEVER, reconstruction_kernel, reconstruction_readout_kernel

__all__ = ["MID_GREY", "ReconstructionState", "reconstruction"]

#: Start (and rest) level of every pixel: half of the 8-bit range, as in the paper.
MID_GREY = 128.0
_OUTPUTS = ("float", "uint8", "raw")


class ReconstructionState:
    """The filter's per-pixel state, fed packet by packet: the same image whatever the packet cuts.

    ``level`` holds each pixel's brightness relative to mid-grey, ``t_last`` its last update.
    """

    def __init__(self, width: int, height: int, *, alpha_per_s: float = 400.0, sigma: float = 32.0):
        positive("reconstruction", alpha_per_s=alpha_per_s, sigma=sigma)
        self.width, self.height = int(width), int(height)
        self.alpha_per_us = float(alpha_per_s) * 1e-6
        self.sigma = float(sigma)
        self.level = np.zeros(self.width * self.height, np.float64)
        self.t_last = np.full(self.width * self.height, NEVER, np.int64)

    def update(self, events) -> None:
        """Apply ``L <- exp(-alpha dt) L + p sigma`` for each event (dt since that pixel's last update)."""
        ev, _ = as_events(events, "reconstruction")
        if ev.sensor_size != (self.width, self.height):
            raise ConfigError(f"reconstruction: events of a {ev.width}x{ev.height} sensor fed to a "
                              f"{self.width}x{self.height} state")
        reconstruction_kernel(ev.t, ev.x, ev.y, ev.p, self.width, self.level, self.t_last, self.alpha_per_us,
                              self.sigma)

    def image(self, t_ref: int, output: str = "float") -> np.ndarray:
        """The image at ``t_ref`` with every pixel decayed to that time (see :func:`reconstruction` for ``output``)."""
        if output not in _OUTPUTS:
            raise ConfigError(f"reconstruction: unknown output {output!r}; choose one of {', '.join(_OUTPUTS)}")
        rel = np.empty(self.width * self.height, np.float64)
        reconstruction_readout_kernel(self.level, self.t_last, int(t_ref), self.alpha_per_us, rel)
        rel = rel.reshape(self.height, self.width)
        if output == "raw":
            return (MID_GREY + rel).astype(np.float32)
        if output == "uint8":
            return np.clip(np.rint(MID_GREY + rel), 0, 255).astype(np.uint8)
        peak = float(np.abs(rel).max()) if rel.size else 0.0
        if peak == 0.0:
            return np.full((self.height, self.width), 0.5, np.float32)
        return (0.5 + 0.5 * rel / peak).astype(np.float32)


def reconstruction(events, *, alpha_per_s: float = 400.0, sigma: float = 32.0, t_ref: int | None = None,
                   output: str = "float") -> np.ndarray:
    """Reconstruct a grey image from events alone (Scheerlinck's complementary filter, the paper's Eqs. 5-6).

    Each pixel starts at mid-grey (128). Per event at pixel ``x``:
    ``L_x <- exp(-alpha * dt_x) * L_x + p * sigma`` on the level relative to mid-grey,
    ``dt_x`` the time since that pixel's last update; at ``t_ref`` every pixel is
    decayed to that time, so the image relaxes to mid-grey with the cut-off ``alpha``.

    Parameters
    ----------
    alpha_per_s : float
        Cut-off α in 1/s. The default 400/s is 1/T for the paper's 2.5 ms ball
        window: an event at the window's start still shows with weight 1/e at its
        end, so the texture of the whole window stays visible.
    sigma : float
        Contrast step per event, grey levels.
    t_ref : int, optional
        Read-out time; default the sample's window end, else the last event's time.
    output : {"float", "uint8", "raw"}
        ``"float"``: float32 in [0, 1], mid-grey at 0.5 and the largest deviation
        at 0 or 1 (normalised, as the paper classifies); ``"uint8"``: ``128 + L``
        clipped to 0..255; ``"raw"``: float32 ``128 + L`` unclipped.

    Returns
    -------
    ndarray, shape (H, W)
    """
    ev, win = as_events(events, "reconstruction")
    state = ReconstructionState(ev.width, ev.height, alpha_per_s=alpha_per_s, sigma=sigma)
    state.update(ev)
    return state.image(reference_time(ev, win, t_ref, "reconstruction"), output)
