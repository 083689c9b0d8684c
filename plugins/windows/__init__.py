"""Window stages and functions: contrast-based windowing (CBW), random and full windows (ALGORITHMS.md §6)."""

from .functional import CBWResult, cbw, contrast_curve, full_window, random_window, sample_span, select_window

__all__ = ["CBWResult", "cbw", "contrast_curve", "full_window", "random_window", "sample_span", "select_window"]
