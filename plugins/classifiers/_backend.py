"""Where the windows and representations of the representation plugins are reached from the classifiers.

The contrast-based window and the HATS, reconstruction and voxel-grid
representations live in their own plugins; this module is the one place that
knows their names, so the classifiers' input specs stay stable if they move.
"""

from __future__ import annotations

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events

_MISSING = "the representation plugins (evsort.plugins.representations / windows) are not available"


def cbw_select(ev: Events, roi: int, window: dict) -> tuple[int, int]:
    """``(start_us, stop_us)`` of the contrast-based window over ``ev``."""
    raise ConfigError(f"window 'cbw': {_MISSING}")


def representation(name: str):
    """The function ``(events, roi, params, sample) -> array`` of a plugin representation, or None."""
    return


def representation_names() -> list[str]:
    return []
