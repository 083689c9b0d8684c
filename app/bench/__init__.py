"""Benchmarks: evsort measured against peer libraries in the same run (``evsort bench ...``)."""
