"""HATS: histograms of averaged time surfaces (Sironi et al. 2018; the paper's §3.4.2)."""

from __future__ import annotations

import numpy as np

from evsort.inspection.errors import ConfigError

from ._common import as_events, positive
from ._hats import HatsSettings, hats_kernel, hats_normalise_kernel

__all__ = ["hats", "hats_grid", "hats_image"]


def hats_grid(width: int, height: int, cell_size: int) -> tuple[int, int]:
    """``(cells across, cells down)``: ``ceil(width / K), ceil(height / K)`` (edge cells may be partial)."""
    return -(-int(width) // int(cell_size)), -(-int(height) // int(cell_size))


def hats(events, *, cell_size: int = 3, rho: int = 1, tau_us: float = 1000.0, memory_us: int | None = None,
         decay: str = "exp", clamp: bool = True) -> np.ndarray:
    """Histograms of averaged time surfaces.

    The ROI is cut into cells of ``K x K`` pixels. Each event's local memory time
    surface covers its ``(2 rho + 1)^2`` neighbourhood and sums, over the earlier
    same-polarity events *of its own cell* there that are at most ``memory_us``
    older, ``exp(-(t_i - t_j) / tau)`` (``decay="exp"``) or ``1 - (t_i - t_j) / (3 tau)``
    (``"lin"``), plus 1 at its own pixel. A cell's histogram per polarity is the sum
    of its events' surfaces divided by their number (zeros without events).

    Parameters
    ----------
    cell_size : int
        K (paper, ROI: 3). Must be at least ``2 rho + 1``, as in tonic.
    rho : int
        Neighbourhood radius (paper: 1).
    tau_us : float
        Decay time constant τ.
    memory_us : int, optional
        How far back a surface looks (tonic's ``time_window``); None: the whole
        input (the paper uses the CBW window, so the whole windowed sample).
    decay : {"exp", "lin"}
        Exponential or linear decay.
    clamp : bool
        Linear decay only: stop at 0 (events older than ``3 tau`` count 0).
        tonic does not clamp (older events count negative); ``clamp=False`` gives its numbers.

    Returns
    -------
    ndarray, float32, shape (n_cells, 2, 2 rho + 1, 2 rho + 1)
        Cell ``c = cy * cells_across + cx`` (row-major over :func:`hats_grid`), then
        polarity (0 OFF, 1 ON), then the surface's row ``dy + rho`` and column
        ``dx + rho``. ``.reshape(-1)`` flattens in that order (tonic's layout);
        :func:`hats_image` lays it out as an image.
    """
    ev, _ = as_events(events, "hats")
    positive("hats", tau_us=tau_us, cell_size=cell_size)
    rho, cell_size = int(rho), int(cell_size)
    if rho < 0:
        raise ConfigError(f"hats: rho must be >= 0, got {rho}")
    if 2 * rho + 1 > cell_size:
        raise ConfigError(f"hats: the surface (2*rho+1 = {2 * rho + 1}) must fit in a cell (cell_size {cell_size})")
    if decay not in ("exp", "lin"):
        raise ConfigError(f"hats: unknown decay {decay!r}; choose 'exp' or 'lin'")
    if memory_us is not None and memory_us < 0:
        raise ConfigError(f"hats: memory_us must be >= 0, got {memory_us}")
    linear = decay == "lin"
    memory = -1 if memory_us is None else int(memory_us)
    if linear and clamp:
        horizon = int(np.floor(3.0 * float(tau_us)))  # the linear surface reaches 0 at 3 tau: older events add nothing
        memory = horizon if memory < 0 else min(memory, horizon)
    gw, gh = hats_grid(ev.width, ev.height, cell_size)
    s = 2 * rho + 1
    acc = np.zeros((gw * gh, 2, s, s), np.float64)
    counts = np.zeros((gw * gh, 2), np.int64)
    settings = HatsSettings(int(ev.width), int(ev.height), cell_size, rho, float(tau_us), memory, linear)
    hats_kernel(ev.t, ev.x, ev.y, ev.p, settings, acc, counts)
    out = np.empty(acc.shape, np.float32)
    hats_normalise_kernel(acc, counts, out)
    return out


def hats_image(hist: np.ndarray, width: int, height: int, cell_size: int) -> np.ndarray:
    """Lay HATS histograms out as a 2-channel image: each cell's surface at the cell's place.

    Parameters
    ----------
    hist : ndarray, shape (n_cells, 2, S, S)
        :func:`hats` output for a ``width x height`` ROI.

    Returns
    -------
    ndarray, shape (2, cells_down * S, cells_across * S), hist's dtype
        ``image[q, cy*S + a, cx*S + b] = hist[cy*cells_across + cx, q, a, b]``.
    """
    gw, gh = hats_grid(width, height, cell_size)
    hist = np.asarray(hist)
    if hist.ndim != 4 or hist.shape[0] != gw * gh or hist.shape[1] != 2 or hist.shape[2] != hist.shape[3]:
        raise ConfigError(f"hats_image: expected histograms of shape ({gw * gh}, 2, S, S) for a {width}x{height} ROI "
                          f"in cells of {cell_size}, got {hist.shape}")
    s = hist.shape[2]
    return hist.reshape(gh, gw, 2, s, s).transpose(2, 0, 3, 1, 4).reshape(2, gh * s, gw * s)
