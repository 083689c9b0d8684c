"""evsort's engine: event model, I/O, stages, pipeline runner and CLI (no Qt here)."""

from evsort.inspection.errors import EvsortError, FormatError, ConfigError, PluginError
from evsort.inspection.events import Events, Frames, Imu, Triggers

__version__ = "0.1.0"

__all__ = [
    "EvsortError",
    "FormatError",
    "ConfigError",
    "PluginError",
    "Events",
    "Frames",
    "Imu",
    "Triggers",
    "__version__",
]
