"""``evsort calibrate hot-pixels``: learn a hot-pixel mask from a recording."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

calibrate_app = typer.Typer(help="Learn per-camera calibration files (hot-pixel masks).", no_args_is_help=True)


@calibrate_app.command("hot-pixels")
def hot_pixels(
    file: Path = typer.Argument(..., help="Recording of a static scene (any readable format)."),
    out: Path = typer.Option(..., "--out", "-o", help="Mask JSON to write."),
    from_s: Optional[float] = typer.Option(None, "--from-s", help="Span start, seconds after the first event."),
    to_s: Optional[float] = typer.Option(None, "--to-s", help="Span end, seconds after the first event."),
    rate_hz: Optional[float] = typer.Option(None, "--rate-hz", help="Hot when firing at least this rate (Hz)."),
    sigma: float = typer.Option(5.0, "--sigma", help="Hot when count > median + SIGMA robust std devs (0 = off)."),
    min_count: int = typer.Option(5, "--min-count", help="Never call a pixel with fewer events hot."),
    merge: Optional[Path] = typer.Option(None, "--merge", help="Existing mask to merge the new pixels into."),
    serial: Optional[str] = typer.Option(None, "--serial", help="Camera serial to record (default: from the file)."),
    top: int = typer.Option(10, "--top", help="How many of the busiest pixels to list."),
):
    """Count events per pixel over a static span and write the hot pixels as a mask JSON.

    A pixel is hot when it passes every enabled test: at least --min-count events,
    a rate of at least --rate-hz, and a count above median + SIGMA x max(1.4826 MAD,
    sqrt(median), 1) over the active pixels.
    """
    from rich.console import Console
    from rich.table import Table

    from evsort.plugins.filters.calibration import learn_hot_pixels
    from evsort.plugins.filters.hot_pixels import HotPixelMask

    report = learn_hot_pixels(file, from_s=from_s, to_s=to_s, rate_hz=rate_hz, sigma=sigma or None,
                              min_count=min_count, camera_serial=serial)
    mask = report.mask
    n_new = len(mask)
    if merge is not None:
        mask = HotPixelMask.load(merge).merge(mask)
    mask.save(out)
    pc = report.counts
    con = Console()
    con.print(
        f"{n_new} hot pixel{'s' if n_new != 1 else ''} of {pc.width}x{pc.height} "
        f"({pc.events:,} events over {pc.duration_s:.3f} s; rule: {report.describe()})"
        + (f"; {len(mask)} after merging with {merge}" if merge is not None else "")
    )
    rows = report.top(top)
    if rows:
        table = Table(title="busiest pixels")
        for col in ("x", "y", "events", "rate Hz", "hot"):
            table.add_column(col, justify="right")
        for x, y, c, r in rows:
            table.add_row(str(x), str(y), str(c), f"{r:.1f}", "yes" if (x, y) in report.mask else "")
        con.print(table)
    con.print(f"wrote {out}")


def register(app: typer.Typer) -> None:
    app.add_typer(calibrate_app, name="calibrate")
