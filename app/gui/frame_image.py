"""The event view's picture as Qt draws it fastest: 32-bit ``0xffRRGGBB`` pixels, made in the player thread.

Qt paints a window from ``Format_RGB32`` images without converting them; an
``RGB888`` or grey image is converted on every paint (measured offscreen on a
2-core AMD EPYC: 4.2 ms per paint of a 640×480 RGB888 image scaled to the view,
1.1 ms for the same pixels as RGB32), and pyqtgraph's ``ImageItem`` in addition
rescaled the uint8 image through its levels on every paint (~5 ms). Packing the
pixels costs ~0.9 ms, in the player thread beside the rendering, so the UI
thread only wraps the array in a ``QImage`` and draws it.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QRectF
from PySide6.QtGui import QImage

__all__ = ["FrameItem", "to_rgb32"]


def _to_uint8(img: np.ndarray) -> np.ndarray:
    """8-bit pixels: integer images stretched from 0 to their type's maximum, floats from their min to max."""
    if img.dtype == np.uint8:
        return img
    if np.issubdtype(img.dtype, np.integer):  # e.g. 10- or 16-bit APS frames
        lo, hi = 0.0, float(np.iinfo(img.dtype).max)
    else:
        lo, hi = float(np.nanmin(img)), float(np.nanmax(img))
    scale = 255.0 / (hi - lo) if hi > lo else 1.0
    out = (np.nan_to_num(img.astype(np.float32)) - lo) * scale
    return np.clip(out, 0, 255).astype(np.uint8)


def to_rgb32(img: np.ndarray) -> np.ndarray:
    """``(h, w)`` uint32 ``0xffRRGGBB`` of an ``(h, w)`` grey or ``(h, w, 3)`` RGB image of any number type."""
    img = _to_uint8(np.asarray(img))
    h, w = img.shape[:2]
    out = np.empty((h, w, 4), np.uint8)  # byte order B, G, R, A = 0xAARRGGBB in a little-endian uint32
    if img.ndim == 2:
        out[..., 0] = img
        out[..., 1] = img
        out[..., 2] = img
    else:
        out[..., 0] = img[..., 2]
        out[..., 1] = img[..., 1]
        out[..., 2] = img[..., 0]
    out[..., 3] = 255
    if np.little_endian:
        return out.view(np.uint32)[..., 0]
    return out[..., ::-1].copy().view(np.uint32)[..., 0]


class FrameItem(pg.GraphicsObject):
    """Draws an RGB32 pixel array at one unit per pixel, with no levels, lookup table or conversion per paint."""

    def __init__(self):
        super().__init__()
        self._pixels: np.ndarray | None = None  # the QImage borrows this array's memory: keep it alive
        self._qimage: QImage | None = None
        self._rect = QRectF()

    def set_pixels(self, rgb32: np.ndarray) -> None:
        """Show ``(h, w)`` uint32 ``0xffRRGGBB`` pixels (:func:`to_rgb32`)."""
        pixels = np.ascontiguousarray(rgb32, np.uint32)
        h, w = pixels.shape
        self._pixels = pixels
        self._qimage = QImage(pixels.data, w, h, w * 4, QImage.Format_RGB32)
        rect = QRectF(0, 0, w, h)
        if rect != self._rect:
            self.prepareGeometryChange()
            self._rect = rect
        self.update()

    def qimage(self) -> QImage | None:
        """What is drawn now (tests read it)."""
        return self._qimage

    def boundingRect(self) -> QRectF:
        return QRectF(self._rect)

    def paint(self, painter, option, widget=None) -> None:
        if self._qimage is not None:
            painter.drawImage(self._rect, self._qimage)
