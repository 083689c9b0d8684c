"""MatrixLSTM's input (Cannici et al.; the paper's §3.4.3): each active pixel's event sequence, packed for one LSTM."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evsort.inspection.errors import ConfigError

from ._common import as_events, span
from ._kernels import PackedSequences, SequenceFrame, pixel_sequences_kernel

__all__ = ["FEATURES", "PixelSequences", "matrixlstm_input"]

#: Columns of :attr:`PixelSequences.features`.
FEATURES = ("polarity", "dt_norm")


@dataclass
class PixelSequences:
    """Events grouped by pixel, ready for one LSTM that runs every pixel as one batch.

    Attributes
    ----------
    pixels : ndarray, int64, shape (P,)
        Flat index ``y * width + x`` of each active pixel, ascending.
    offsets : ndarray, int64, shape (P + 1,)
        Pixel ``k``'s events are ``features[offsets[k]:offsets[k + 1]]``, in time order.
    features : ndarray, float32, shape (E, 2)
        Per event (columns :data:`FEATURES`): polarity (-1 / +1) and the time
        since the previous event at the same pixel (for a pixel's first event:
        since the window's start) divided by the window's length.
    width, height : int
        The ROI.
    """

    pixels: np.ndarray
    offsets: np.ndarray
    features: np.ndarray
    width: int
    height: int

    @property
    def lengths(self) -> np.ndarray:
        """Events per active pixel, int64 (P,)."""
        return np.diff(self.offsets)

    def __len__(self) -> int:
        return int(self.pixels.shape[0])

    def padded(self, max_len: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(P, L, 2)`` float32 sequences zero-padded at the end, and their lengths (for ``pack_padded_sequence``).

        ``max_len`` keeps each pixel's *last* ``max_len`` events (the LSTM's last output is what is kept).
        """
        lengths = self.lengths
        if max_len is not None:
            if max_len < 1:
                raise ConfigError(f"matrixlstm_input: max_len must be at least 1, got {max_len}")
            lengths = np.minimum(lengths, max_len)
        longest = int(lengths.max()) if len(lengths) else 0
        out = np.zeros((len(self), longest, self.features.shape[1]), np.float32)
        if longest:
            starts = self.offsets[1:] - lengths
            rows = np.repeat(np.arange(len(self)), lengths)
            cols = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)
            out[rows, cols] = self.features[np.repeat(starts, lengths) + cols]
        return out, lengths.astype(np.int64)

    def scatter(self, values: np.ndarray) -> np.ndarray:
        """Place one vector per active pixel (e.g. the LSTM's last outputs, ``(P, C)``) on a ``(C, H, W)`` image.

        Pixels without events get 0.
        """
        values = np.asarray(values)
        if values.ndim != 2 or values.shape[0] != len(self):
            raise ConfigError(f"matrixlstm_input: expected ({len(self)}, C) values, one row per active pixel, "
                              f"got shape {values.shape}")
        img = np.zeros((values.shape[1], self.height * self.width), values.dtype)
        img[:, self.pixels] = values.T
        return img.reshape(values.shape[1], self.height, self.width)


def matrixlstm_input(events, *, t_start: int | None = None, t_end: int | None = None) -> PixelSequences:
    """Group the events by pixel with MatrixLSTM's features (polarity, normalised time since the pixel's last event).

    The paper runs MatrixLSTM over the whole stream as one interval (no CBW):
    pass the sample's full events (or an ObjectSample without window).

    Parameters
    ----------
    t_start, t_end : int, optional
        The window whose length normalises the times; default the sample's
        window, else first to last event.

    Returns
    -------
    PixelSequences
    """
    ev, win = as_events(events, "matrixlstm_input")
    t0, t1 = span(ev, win, t_start, t_end, "matrixlstm_input")
    n_pix = ev.width * ev.height
    n = len(ev)
    offsets = np.zeros(n_pix + 1, np.int64)
    order = np.empty(n, np.int64)
    feats = np.empty((n, 2), np.float32)
    inv = 1.0 / (t1 - t0) if t1 > t0 else 1.0
    pixel_sequences_kernel(ev.t, ev.x, ev.y, ev.p, SequenceFrame(int(ev.width), n_pix, int(t0), float(inv)),
                           PackedSequences(offsets, order, feats))
    counts = np.diff(offsets)
    active = np.flatnonzero(counts).astype(np.int64)
    packed_offsets = np.concatenate(([0], np.cumsum(counts[active]))).astype(np.int64)
    return PixelSequences(active, packed_offsets, feats, ev.width, ev.height)
