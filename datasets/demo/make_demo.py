"""Rebuild the bundled demo recordings: ``python -m evsort.datasets.demo.make_demo [OUT_DIR]``.

Fixed seeds and settings, so the files only change when the simulator does.
Each recording is well under 2 s and a few MB: AEDAT4 with zstd compression,
events plus 25 fps APS frames, and a ``.truth.json`` beside it.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..synthetic import simulate
from . import FILES, HERE

#: What each demo shows: every class at least once (balls) or three times (beans), some
#: noise and two hot pixels so the filters have something to remove.
DEMOS = {
    "freefall": dict(scene="freefall", objects=7, seed=20240601, noise_hz=0.2, hot_pixels=2),
    "conveyor": dict(scene="conveyor", objects=6, seed=20240602, noise_hz=0.2, hot_pixels=2),
}


def make(out_dir: Path = HERE) -> list[dict]:
    """Write both demo recordings into ``out_dir``; return the writers' summaries."""
    out = []
    for name, kw in DEMOS.items():
        rec = simulate(**kw)
        summary = rec.write(Path(out_dir) / FILES[name], compression="zstd_high")
        summary["duration_us"] = rec.duration_us
        out.append(summary)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out_dir = Path(argv[0]) if argv else HERE
    for s in make(out_dir):
        size = Path(s["path"]).stat().st_size
        print(
            f"{s['path']}: {s['events']:,} events, {s['frames']} frames, {s['duration_us'] / 1e6:.3f} s, "
            f"{size / 1e6:.2f} MB"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
