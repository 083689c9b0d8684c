"""One result row per decided object: the schema every sink writes (CSV, JSON lines, SQLite, UDP, stdout).

The first columns are fixed and in this order (:data:`RESULT_COLUMNS`):
``recording, object_id, t_start_us, t_end_us, x_px, y_px, vx_px_per_ms,
vy_px_per_ms, label, confidence, decision, cross_t_us, cross_x_px, cross_y_px,
eject_t_us, nozzle, stream_latency_us, processing_latency_us``.

* ``x_px … vy_px_per_ms``: the track state the sorter used, at its own time (``state_t_us``);
* ``cross_*``: when and where the centre is predicted to cross the ejection line;
* ``eject_t_us``: when the valve is told to open; ``nozzle``: the first nozzle to fire
  (``nozzles``: all of them, ``;``-separated);
* ``decision``: ``eject``, ``pass``, ``unsure`` (third bin), ``late``, ``off_bar`` or
  ``no_crossing`` (``intended``: what it would have been in time);
* latencies in µs: stream (decision time in the stream's clock − end of the window)
  and processing (wall time from the arrival of the packet that closed the window).

:data:`EXTRA_COLUMNS` follow; among them ``revision`` (0: the first decision; k: the
sorter refined the crossing k times from the tracker's later states, see the
``eject`` stage) and ``cross_t0_us`` / ``eject_t0_us`` (the first decision's crossing
and firing time). A batch run (``evsort classify``) writes each object's latest
revision; a live run (``evsort run``) writes every revision as it is made (a
correction record: same object, higher ``revision``). :func:`latest_revisions`
keeps the newest row per object.
"""

from __future__ import annotations

import math

from .objects import Decision

__all__ = [
    "ALL_COLUMNS",
    "COLUMN_TYPES",
    "EXTRA_COLUMNS",
    "RESULT_COLUMNS",
    "compare_key",
    "decision_row",
    "latest_revisions",
]

RESULT_COLUMNS = (
    "recording",
    "object_id",
    "t_start_us",
    "t_end_us",
    "x_px",
    "y_px",
    "vx_px_per_ms",
    "vy_px_per_ms",
    "label",
    "confidence",
    "decision",
    "cross_t_us",
    "cross_x_px",
    "cross_y_px",
    "eject_t_us",
    "nozzle",
    "stream_latency_us",
    "processing_latency_us",
)
EXTRA_COLUMNS = (
    "state_t_us",
    "ax_px_per_ms2",
    "ay_px_per_ms2",
    "nozzles",
    "valve_close_us",
    "window_start_us",
    "window_end_us",
    "t_decision_us",
    "intended",
    "n_events",
    "revision",
    "cross_t0_us",
    "eject_t0_us",
)
ALL_COLUMNS = RESULT_COLUMNS + EXTRA_COLUMNS

#: SQL type of each column (also what the CSV reader converts back to).
COLUMN_TYPES = {c: "REAL" for c in ALL_COLUMNS}
COLUMN_TYPES.update({c: "TEXT" for c in ("recording", "label", "decision", "nozzles", "intended")})
COLUMN_TYPES.update(
    {
        c: "INTEGER"
        for c in (
            "object_id",
            "t_start_us",
            "t_end_us",
            "eject_t_us",
            "nozzle",
            "valve_close_us",
            "window_start_us",
            "window_end_us",
            "t_decision_us",
            "n_events",
            "revision",
            "eject_t0_us",
        )
    }
)


def _num(v, nd: int = 3):
    if v is None:
        return None
    v = float(v)
    return round(v, nd) if math.isfinite(v) else None


def decision_row(d: Decision, recording: str | None = None) -> dict:
    """The result row of one decision (keys :data:`ALL_COLUMNS`; None where a value does not apply)."""
    o = d.object
    s = o.state if o is not None else None
    row = {
        "recording": recording if recording is not None else (d.source or (o.source if o else None)),
        "object_id": int(d.object_id),
        "t_start_us": o.t_start_us if o else None,
        "t_end_us": o.t_end_us if o else None,
        "x_px": _num(s.x_px) if s else None,
        "y_px": _num(s.y_px) if s else None,
        "vx_px_per_ms": _num(s.vx_px_per_ms, 5) if s else None,
        "vy_px_per_ms": _num(s.vy_px_per_ms, 5) if s else None,
        "label": d.label,
        "confidence": _num(d.confidence, 5),
        "decision": d.action,
        "cross_t_us": _num(d.cross_t_us, 1),
        "cross_x_px": _num(d.cross_x_px),
        "cross_y_px": _num(d.cross_y_px),
        "eject_t_us": d.actuate_at_us,
        "nozzle": d.nozzle,
        "stream_latency_us": _num(d.stream_latency_us, 1),
        "processing_latency_us": _num(d.processing_latency_us, 1),
        "state_t_us": _num(s.t_us, 1) if s else None,
        "ax_px_per_ms2": _num(s.ax_px_per_ms2, 6) if s else None,
        "ay_px_per_ms2": _num(s.ay_px_per_ms2, 6) if s else None,
        "nozzles": ";".join(str(k) for k in d.nozzles) if d.nozzles else None,
        "valve_close_us": d.extra.get("valve_close_us"),
        "window_start_us": o.window_us[0] if o and o.window_us else None,
        "window_end_us": o.window_end_us if o else None,
        "t_decision_us": d.t_decision_us,
        "intended": d.extra.get("intended"),
        "n_events": o.n_events if o else None,
        "revision": d.revision,
        "cross_t0_us": _num(d.extra.get("cross_t0_us"), 1),
        "eject_t0_us": d.extra.get("eject_t0_us"),
    }
    return row


def compare_key(row: dict) -> tuple:
    """A row without its wall-clock column: equal for equal decisions however fast the machine ran."""
    return tuple(row.get(c) for c in ALL_COLUMNS if c != "processing_latency_us")


def latest_revisions(rows: list[dict]) -> list[dict]:
    """One row per (recording, object): the highest ``revision``, in the order objects were first decided."""
    best: dict[tuple, dict] = {}
    for r in rows:
        key = (r.get("recording"), r.get("object_id"))
        old = best.get(key)
        if old is None or (r.get("revision") or 0) >= (old.get("revision") or 0):
            best[key] = r
    return list(best.values())
