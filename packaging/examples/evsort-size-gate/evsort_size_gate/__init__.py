"""evsort-size-gate: label objects by their measured extent (an example third-party evsort stage)."""

from .stage import SizeGate, SizeGateConfig, extent_px

__all__ = ["SizeGate", "SizeGateConfig", "extent_px"]
__version__ = "0.1.0"
