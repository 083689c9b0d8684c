"""The ``tracks.jsonl`` output of ``evsort track``: one JSON object per tracked object."""

from __future__ import annotations

import json

from .objects import ObjectSample


def sample_record(s: ObjectSample) -> dict:
    """The JSON record of one object (keys scripts rely on)."""
    return {
        "object_id": int(s.object_id),
        "t_start_us": int(s.t_start_us),
        "t_end_us": int(s.t_end_us),
        "fully_visible_us": list(s.fully_visible_us) if s.fully_visible_us else None,
        "n_events": int(s.n_events),
        "roi_size": int(s.roi_size),
        "handoff_us": int(s.handoff_us) if s.handoff_us is not None else None,
        "label": s.label,
        "source": s.source,
        "track": [
            [
                int(round(r[0])),
                round(float(r[1]), 3),
                round(float(r[2]), 3),
                round(float(r[3]), 4),
                round(float(r[4]), 4),
            ]
            for r in s.track
        ],
    }


def write_record(f, s: ObjectSample) -> None:
    f.write(json.dumps(sample_record(s)) + "\n")
    f.flush()
