"""The statistics dock: event rate into and out of every stage, and objects per second.

Rates are differences of the runner's cumulative meters over the last
``window_s`` of *stream* time, so they read the same at any playback speed.

The rates are computed on every frame (:attr:`StatsPanel.last`), but the table is
redrawn only while the dock is visible, at most :data:`REDRAW_S` apart, and only
the cells whose text changed: a table that resizes its columns to their contents
re-measures itself on every cell set, which took most of the UI thread's time
per frame (80 % in a profile of ``evsort bench gui``) even with the dock hidden.
"""

from __future__ import annotations

import time
from collections import deque

from PySide6.QtWidgets import (
    QHeaderView,
    QLabel,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from evsort.inspection.playback import MeterSnapshot

__all__ = ["StatsPanel", "rates"]

#: Shortest wall time between two redraws of the table (rates over 1 s do not need more).
REDRAW_S = 0.25


def rates(old: MeterSnapshot, new: MeterSnapshot) -> tuple[list[tuple[str, str, float, float]], float]:
    """Per stage ``(id, kind, events in /s, events out /s)`` and objects /s between two snapshots."""
    dt = (new.t_us - old.t_us) / 1e6
    if dt <= 0:
        return [], 0.0
    before = {r[0]: r for r in old.rows}
    out = []
    for sid, kind, ein, eout in new.rows:
        b = before.get(sid, (sid, kind, 0, 0))
        if ein < b[2]:  # counters restarted (seek): no rate this time
            return [], 0.0
        out.append((sid, kind, (ein - b[2]) / dt, (eout - b[3]) / dt))
    return out, max(0, new.samples - old.samples) / dt


def _fmt(rate: float) -> str:
    if rate >= 1e6:
        return f"{rate / 1e6:.2f} M/s"
    if rate >= 1e3:
        return f"{rate / 1e3:.1f} k/s"
    return f"{rate:.0f} /s"


class StatsPanel(QWidget):
    def __init__(self, window_s: float = 1.0, parent=None):
        super().__init__(parent)
        self.window_us = int(window_s * 1e6)
        self._snaps: deque[MeterSnapshot] = deque()
        lay = QVBoxLayout(self)
        self.table = QTableWidget(0, 4)
        self.table.setObjectName("stats_table")
        self.table.setHorizontalHeaderLabels(["stage", "events in", "events out", "kept"])
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeToContents)
        self.table.verticalHeader().hide()
        lay.addWidget(self.table)
        self.objects = QLabel("objects: –")
        self.objects.setObjectName("objects_rate")
        lay.addWidget(self.objects)
        #: Last computed rows (tests and the rerun logger read them).
        self.last: list[tuple[str, str, float, float]] = []
        self.objects_per_s = 0.0
        self._drawn_at = float("-inf")
        self._stale = False

    def reset(self) -> None:
        self._snaps.clear()

    def showEvent(self, ev) -> None:
        super().showEvent(ev)
        self.redraw_if_stale()

    def redraw_if_stale(self) -> None:
        """Draw rates computed while the table could not be seen (the dock's tab was just raised)."""
        if self._stale:
            self.redraw()

    def seen(self) -> bool:
        """Whether any of the table can be seen: a dock behind another tab is "visible" to Qt but shows nothing."""
        return self.isVisible() and not self.visibleRegion().isEmpty()

    def update_meters(self, snap: MeterSnapshot) -> None:
        s = self._snaps
        if s and snap.t_us < s[-1].t_us:
            s.clear()
        s.append(snap)
        while len(s) > 2 and s[1].t_us <= snap.t_us - self.window_us:
            s.popleft()
        if len(s) < 2:
            return
        rows, obj = rates(s[0], snap)
        if not rows:
            return
        self.last, self.objects_per_s = rows, obj
        self._stale = True
        if self.seen() and time.perf_counter() - self._drawn_at >= REDRAW_S:
            self.redraw()

    def redraw(self) -> None:
        """Show :attr:`last` in the table (cells whose text is unchanged are left alone)."""
        self._drawn_at = time.perf_counter()
        self._stale = False
        rows = self.last
        if self.table.rowCount() != len(rows):
            self.table.setRowCount(len(rows))
        for i, (sid, kind, rin, rout) in enumerate(rows):
            kept = f"{100 * rout / rin:.1f} %" if rin > 0 and kind == "filter" else ""
            # a tracker's "out" counts its objects' events over their whole life: not a rate worth showing
            shown_out = _fmt(rout) if kind in ("filter", "object") else ""
            for j, text in enumerate((sid, _fmt(rin), shown_out, kept)):
                item = self.table.item(i, j)
                if item is None:
                    self.table.setItem(i, j, QTableWidgetItem(text))
                elif item.text() != text:
                    item.setText(text)
        self.objects.setText(f"objects: {self.objects_per_s:.1f} /s")
