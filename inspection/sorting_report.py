"""A self-contained HTML report of a sorting run: counts, confusion against the truth, eject-time error and latencies.

No plotting library: the histograms are inline SVG, so the report opens in any
browser and the product needs no extra dependency for it.
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

__all__ = ["svg_histogram", "write_report"]

_CSS = """body{font-family:system-ui,sans-serif;margin:2em;max-width:980px;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f3f3f3}h2{margin-top:2em;border-bottom:1px solid #ddd}.figs{display:flex;gap:2em;flex-wrap:wrap}
.note{color:#666;font-size:.9em}"""


def svg_histogram(values, title: str, unit: str, bins: int = 20, width: int = 420, height: int = 180) -> str:
    """An SVG bar histogram of ``values`` (finite ones), with the range and count in the caption."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], np.float64)
    esc = html.escape
    if v.size == 0:
        return f"<figure><figcaption>{esc(title)}: no values</figcaption></figure>"
    lo, hi = float(v.min()), float(v.max())
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    counts, edges = np.histogram(v, bins=bins, range=(lo, hi))
    top = max(int(counts.max()), 1)
    pad = 24
    bw = (width - 2 * pad) / bins
    bars = []
    for k, c in enumerate(counts):
        h = (height - 2 * pad) * c / top
        bars.append(f'<rect x="{pad + k * bw:.1f}" y="{height - pad - h:.1f}" width="{bw - 1:.1f}" height="{h:.1f}" '
                    f'fill="#4a7fb5"><title>{edges[k]:.1f} to {edges[k + 1]:.1f} {esc(unit)}: {c}</title></rect>')
    axis = (f'<line x1="{pad}" y1="{height - pad}" x2="{width - pad}" y2="{height - pad}" stroke="#333"/>'
            f'<text x="{pad}" y="{height - 6}" font-size="11">{lo:.1f}</text>'
            f'<text x="{width - pad}" y="{height - 6}" font-size="11" text-anchor="end">{hi:.1f} {esc(unit)}</text>'
            f'<text x="{pad}" y="14" font-size="11">max {top}</text>')
    return (f'<figure><svg width="{width}" height="{height}" xmlns="http://www.w3.org/2000/svg">{"".join(bars)}{axis}'
            f"</svg><figcaption>{esc(title)} (n = {v.size}, median {np.median(v):.1f} {esc(unit)})</figcaption></figure>")


def _table(header, rows) -> str:
    esc = html.escape
    head = "".join(f"<th>{esc(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{esc(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _fmt(x, nd=1):
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def write_report(path: str | Path, scenes: list[dict], title: str = "evsort sorting report") -> Path:
    """Write the report; each scene is ``{"name", "rows", "score" (SortingScore or None), "summary" (dict)}``."""
    esc = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{esc(title)}</title><style>{_CSS}</style>"
             f"</head><body><h1>{esc(title)}</h1>"]
    for sc in scenes:
        rows, score, summ = sc["rows"], sc.get("score"), sc.get("summary") or {}
        parts.append(f"<h2>{esc(sc['name'])}</h2>")
        if summ:
            parts.append(_table(["objects", "events", "events/s", "real-time factor", "stream latency p50/p99 (µs)",
                                 "processing latency p50/p99 (µs)"],
                                [[summ.get("objects"), summ.get("events"), _fmt(summ.get("events_per_s"), 0),
                                  _fmt(summ.get("real_time_factor")),
                                  f"{_fmt(summ['stream_latency_us']['p50'])} / {_fmt(summ['stream_latency_us']['p99'])}",
                                  f"{_fmt(summ['processing_latency_us']['p50'])} / "
                                  f"{_fmt(summ['processing_latency_us']['p99'])}"]]))
        counts: dict = {}
        for r in rows:
            counts.setdefault(str(r.get("label")), {}).setdefault(str(r.get("decision")), 0)
            counts[str(r.get("label"))][str(r.get("decision"))] += 1
        decisions = sorted({d for v in counts.values() for d in v})
        parts.append("<h3>Objects per class and decision</h3>")
        parts.append(_table(["class", *decisions], [[c, *(v.get(d, 0) for d in decisions)] for c, v in sorted(counts.items())]))
        if score is not None:
            parts.append("<h3>Against the ground truth</h3>")
            parts.append(_table(["truth objects", "matched", "correct", "wrongly ejected", "missed", "late", "unsure"],
                                [[score.truth_objects, score.matched, score.correct, score.wrongly_ejected, score.missed,
                                  score.late, score.unsure]]))
            preds = sorted({p for v in score.confusion.values() for p in v})
            parts.append("<p>Confusion (rows: true class, columns: predicted)</p>")
            parts.append(_table(["true \\ predicted", *preds],
                                [[t, *(v.get(p, 0) for p in preds)] for t, v in score.confusion.items()]))
            parts.append(_table(["class", "bin", "objects", "yield", "purity"],
                                [[c, v["bin"], v["objects"], _fmt(v["yield"], 2), _fmt(v["purity"], 2)]
                                 for c, v in score.per_class.items()]))
        figs = []
        if score is not None:
            figs.append(svg_histogram([p["cross_t_error_us"] for p in score.per_object],
                                      "eject-time error (predicted − true crossing)", "µs"))
        figs.append(svg_histogram([r.get("stream_latency_us") for r in rows], "stream latency", "µs"))
        figs.append(svg_histogram([r.get("processing_latency_us") for r in rows], "processing latency", "µs"))
        parts.append("<div class='figs'>" + "".join(figs) + "</div>")
    parts.append("<p class='note'>Written by evsort. Stream latency: decision time in the stream's clock − end of "
                 "the object's window. Processing latency: wall time from the arrival of the packet that closed the "
                 "window to the decision.</p></body></html>")
    path = Path(path)
    path.write_text("".join(parts), encoding="utf-8")
    return path
